"""The main job runs end to end on the shipped emulators: plots, figures, videos and a page
whose links all exist. One small run of the demo serves every test here."""

from __future__ import annotations

import html.parser

import pytest
from test_render import read_mp4

from neuroanimator.demo import run_demo, shipped
from neuroanimator.export.viewer import app_dir, chromium_path

BUILT = (app_dir() / "index.html").is_file()

pytestmark = [
    pytest.mark.skipif("pendulum" not in shipped(), reason="no shipped pendulum emulator"),
    pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning"),  # ffmpeg subprocesses
]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    res = run_demo(
        out,
        n_trajectories=8,
        repeats=1,
        bench_steps=4,  # the teachers' 1024 trajectories over 40 super steps took half a minute
        seconds=0.5,
        fps=10,
        video_size=(64, 64),
        baseline_s=1.0,
        control_iterations=40,  # a cheap plan: the page is under test here, not the control
    )
    return out, res


def test_demo_writes_plot_and_figures(demo):
    out, res = demo
    assert set(res) == set(shipped())
    for name, r in res.items():
        png = out / f"{name}_paths.png"
        assert png.is_file() and png.read_bytes()[:8] == PNG
        assert r["speed"]["speedup_batch1"] > 0 and r["speed"]["steps"] == 4
        assert len(r["accuracy"]["median"]) == len(r["accuracy"]["horizons_s"])
        # the shipped emulators predict their own error: the page says how well
        un = r["accuracy"]["uncertainty"]
        assert un["n_trajectories"] == 8 and un["typical"]["predicted_median"][0] > 0
    page = (out / "index.html").read_text()
    assert page.count("<h3>Knowing when it is lost</h3>") == len(res)
    assert page.count("over 4 super steps, medians of 1 alternating repeats") == len(res)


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


class _Summary(html.parser.HTMLParser):
    """The rows of the page's summary table, as text cells."""

    def __init__(self):
        super().__init__()
        self.rows: list[list[str]] = []
        self._in, self._cell = False, None

    def handle_starttag(self, tag, attrs):
        if tag == "table" and ("class", "summary") in attrs:
            self._in = True
        elif self._in and tag == "tr":
            self.rows.append([])
        elif self._in and tag in ("td", "th"):
            self._cell = ""

    def handle_endtag(self, tag):
        if tag == "table":
            self._in = False
        elif self._in and tag in ("td", "th") and self._cell is not None:
            self.rows[-1].append(self._cell.strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


def test_summary_table_matches_the_results(demo):
    out, res = demo
    parser = _Summary()
    parser.feed((out / "index.html").read_text(encoding="utf-8"))
    head, *rows = parser.rows
    assert head[:3] == ["model", "speedup, batch 1", "batch 1024"]
    assert [r[0] for r in rows] == list(res)
    for row in rows:
        r = res[row[0]]
        assert row[1] == f"{r['speed']['speedup_batch1']:.0f}×"
        assert row[2] == f"{r['speed']['speedup_batch1024']:.0f}×"
        hz = [round(h, 6) for h in r["accuracy"]["horizons_s"]]
        for cell, h in zip(row[3:6], (0.5, 1.0, 2.0), strict=True):
            assert cell == f"{100 * r['accuracy']['median'][hz.index(h)]:.3g} %"
        c = r["control"]
        assert row[6] == c["task"]
        word = "success" if c["success"] else "failure"
        assert row[7] == f"{word} in {c['wall_s']:.1f} s"


def test_control_section_has_a_clip_per_task(demo):
    out, res = demo
    parser = _Links()
    parser.feed((out / "index.html").read_text(encoding="utf-8"))
    for name, r in res.items():
        assert isinstance(r["control"]["success"], bool)
        assert ("video", f"{name}_control.mp4") in parser.links, name
        assert ("a", f"#control-{name}") in parser.links
        assert ("img", f"{name}_control_objective.png") in parser.links
        bases = r["control"]["baselines"]
        assert [b["method"] for b in bases] == ["cma-es", "annealing"]
        for b in bases:
            assert b["teacher_evaluations"] > 0
            # each stopped at success or its budget (plus the batch that was running)
            assert b["success"] or b["stopped_because"] == "time budget"


def test_page_fits_the_viewport(demo):
    """In headless Chromium at 1280 px, nothing is wider than the window."""
    if chromium_path() is None:
        pytest.skip("no chromium (Debian's package) installed")
    sync_api = pytest.importorskip("playwright.sync_api")
    out, _ = demo
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path(), args=["--no-sandbox"])
        page = b.new_page(viewport={"width": 1280, "height": 900})
        page.goto((out / "index.html").as_uri())
        wide = page.evaluate(
            "[...document.querySelectorAll('body *')].filter(e => "
            "e.getBoundingClientRect().right > window.innerWidth + 1).map(e => e.tagName)"
        )
        scroll = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
        page.screenshot(path=str(out / "page.png"), full_page=False)
        b.close()
    assert wide == [] and scroll <= 0
    assert (out / "page.png").read_bytes()[:8] == PNG
