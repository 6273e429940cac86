"""Mass-spring rendering: frames of the right size, with panels that differ where the bodies do."""

from __future__ import annotations

import numpy as np

from neuroanimator.models.dolphin import Dolphin
from neuroanimator.render.springs import spring_frames


def test_spring_frames_side_by_side():
    t = Dolphin()
    s = np.repeat(t.rest_state()[None], 2, axis=0)
    bent = s.copy()
    bent[1, 1 : 3 * t.body.nnode : 3] += 0.2  # shift every node's y in the second frame
    frames = list(spring_frames(t, [s, bent], ["teacher", "emulator"], width=120, height=100))
    assert len(frames) == 2
    assert frames[0].shape == (100, 240, 3) and frames[0].dtype == np.uint8
    assert (frames[0] < 128).any()  # something is drawn
    # the unchanged panel is drawn the same in both frames, the moved one is not
    np.testing.assert_array_equal(frames[0][:, :120], frames[1][:, :120])
    assert not np.array_equal(frames[0][:, 120:], frames[1][:, 120:])
