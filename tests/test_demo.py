"""The main job runs end to end on the shipped emulators: plots, figures, videos and a page
whose links all exist. One small run of the demo serves every test here."""

from __future__ import annotations

import html.parser

import pytest
from test_render import read_mp4

from neuroanimator.demo import run_demo, shipped
from neuroanimator.viewer import app_dir, chromium_path

BUILT = (app_dir() / "index.html").is_file()

pytestmark = [
    pytest.mark.skipif("pendulum" not in shipped(), reason="no shipped pendulum emulator"),
    pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning"),  # ffmpeg subprocesses
]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    res = run_demo(out, n_trajectories=8, repeats=1, seconds=0.5, fps=10, video_size=(64, 64))
    return out, res


def test_demo_writes_plot_and_figures(demo):
    out, res = demo
    assert set(res) == set(shipped())
    for name, r in res.items():
        png = out / f"{name}_paths.png"
        assert png.is_file() and png.read_bytes()[:8] == PNG
        assert r["speed"]["speedup_batch1"] > 0
        assert len(r["accuracy"]["median"]) == len(r["accuracy"]["horizons_s"])


class _Links(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.links: list[tuple[str, str]] = []

    def handle_starttag(self, tag, attrs):
        self.links += [(tag, v) for k, v in attrs if k in ("src", "href") and v]


def test_demo_page_links_files_that_exist(demo):
    tmp_path, res = demo
    page = tmp_path / "index.html"
    assert res["pendulum"]["page"] == str(page)
    parser = _Links()
    parser.feed(page.read_text(encoding="utf-8"))
    files = [v for _, v in parser.links if not v.startswith("#")]
    for name in res:  # every shipped model has its video and plots on the page
        assert ("video", f"{name}.mp4") in parser.links, name
        assert ("img", f"{name}_error.png") in parser.links
        assert ("img", f"{name}_paths.png") in parser.links
    viewer = [v for v in files if v.startswith("http://")]
    assert viewer == ["http://127.0.0.1:8765/"]  # the one link out: `neuroanimator view`
    for v in set(files) - set(viewer):
        assert "://" not in v and not v.startswith("/"), v  # relative links only
        assert (tmp_path / v).is_file(), v
    if chromium_path() is not None and BUILT:  # the viewer's screenshots are on the page
        for name in res:
            assert ("img", f"viewer-{name}.png") in parser.links, name
            assert (tmp_path / f"viewer-{name}.png").read_bytes()[:8] == PNG
    _, frames = read_mp4(tmp_path / "pendulum.mp4")
    assert len(frames) == res["pendulum"]["video"]["frames"] == 6
    assert "<table>" in page.read_text(encoding="utf-8")
