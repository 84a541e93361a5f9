"""The browsable report: one HTML page per executed notebook, outputs included, an index with
thumbnails and one-line verdicts, and every link inside it resolves."""

from __future__ import annotations

import contextlib
import functools
import http.server
import json
import re
import shutil
import subprocess
import threading
from html.parser import HTMLParser
from pathlib import Path

import pytest

from paper_repro.cli import main as cli_main
from paper_repro.report import summary_line

FIGURES = Path(__file__).resolve().parent.parent / "figures"
QUICK = ["theory_transition_bound", "theory_cvar_dual_cvxpy"]


class _Links(HTMLParser):
    """Every href and src of a page, and every id it defines."""

    def __init__(self):
        super().__init__()
        self.links: list[str] = []
        self.ids: set[str] = set()
        self.images: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if a.get("id"):
            self.ids.add(a["id"])
        for key in ("href", "src"):
            if a.get(key):
                self.links.append(a[key])
        if tag == "img" and a.get("src"):
            self.images.append(a["src"])


def parse(path: Path) -> _Links:
    p = _Links()
    p.feed(path.read_text())
    return p


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """Two theory notebooks run quick into a folder of their own, then the report of them."""
    base = tmp_path_factory.mktemp("report")
    figures, out = base / "figures", base / "report"
    assert (
        cli_main(
            ["figures", "--quick", "--no-sweep", "--figures-dir", str(figures)] + ["--only", *QUICK]
        )
        == 0
    )
    code = cli_main(
        ["report", "--notebooks-dir", str(figures / "notebooks"), "--out", str(out), "--no-api"]
    )
    assert code == 0
    return figures, out


def test_every_notebook_has_a_page_with_its_images_and_no_error(report):
    figures, out = report
    for name in QUICK:
        page = out / f"{name}.html"
        assert page.stat().st_size > 0
        images = parse(page).images
        assert any(src.startswith("data:image/png;base64,") for src in images), name
        nb = json.loads((figures / "notebooks" / f"{name}.ipynb").read_text())
        errors = [
            o for c in nb["cells"] for o in c.get("outputs", []) if o.get("output_type") == "error"
        ]
        assert errors == [] and "Traceback" not in page.read_text()


def test_the_index_shows_each_notebooks_thumbnail_and_verdict(report):
    figures, out = report
    index = out / "index.html"
    links = parse(index)
    text = index.read_text()
    for name in QUICK:
        assert f"{name}.html" in links.links and f"thumbs/{name}.png" in links.images
        summary = json.loads((figures / f"{name}_summary.json").read_text())
        assert (
            f"{summary['n_rows'] if 'n_rows' in summary else summary['cvar_lp']['n_rows']:,} cases"
            in text
        )
        assert (out / "thumbs" / f"{name}.png").read_bytes() == (
            figures / f"{name}.png"
        ).read_bytes()
    assert text.count("quick run") == len(QUICK)  # made with quick=True, and it says so


def test_every_link_of_the_report_resolves(report):
    _, out = report
    pages = sorted(out.glob("*.html"))
    assert len(pages) == len(QUICK) + 1
    for page in pages:
        parsed = parse(page)
        for link in parsed.links:
            if re.match(r"^(https?:|data:|mailto:)", link):
                continue
            target, _, anchor = link.split("?")[0].partition("#")
            file = (page.parent / target) if target else page
            assert file.is_file(), f"{page.name}: {link} does not exist"
            if anchor:
                assert anchor in parse(file).ids, f"{page.name}: no #{anchor} in {file.name}"
        if page.name != "index.html":
            assert "index.html" in parsed.links  # the way back


def test_report_without_executed_notebooks_says_how_to_make_them(tmp_path, capsys):
    code = cli_main(["report", "--notebooks-dir", str(tmp_path / "none"), "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "no executed notebooks in" in err and "make figures" in err


@pytest.mark.parametrize("path", sorted(FIGURES.glob("*_summary.json")), ids=lambda p: p.stem)
def test_every_shipped_summary_gives_a_one_line_verdict(path):
    name = path.stem.removesuffix("_summary")
    summary = json.loads(path.read_text())
    line = summary_line(name, summary)
    assert line and "\n" not in line and len(line) < 400
    if "verdict_counts" in summary:
        counts = summary["verdict_counts"]
        assert f"{sum(counts.values())} comparisons: {counts.get('holds', 0)} hold" in line
    if "n_violations" in summary and name.startswith("theory_"):
        assert f"{summary['n_violations']} violations" in line


def test_no_page_loads_anything_from_the_network(report):
    """Offline, a page must render whole: its scripts, MathJax included, and styles are local
    (the pages once loaded MathJax and require.js from a CDN, so the math showed as raw $)."""
    _, out = report
    for page in sorted(out.rglob("*.html")):
        text = page.read_text()
        remote = re.findall(r'<(?:script|link|img)[^>]+(?:src|href)="(https?://[^"]+)"', text)
        assert remote == [], (page.name, remote[:3])
        if page.name != "index.html":
            src = re.search(r'<script src="([^"]*MathJax\.js)[^"]*"', text)
            assert src and (page.parent / src.group(1)).is_file(), page.name


def test_pages_hide_the_code_and_titles_show_no_backticks(report, tmp_path):
    figures, out = report
    nb = json.loads((figures / "notebooks" / f"{QUICK[0]}.ipynb").read_text())
    code = next(
        "".join(c["source"])
        for c in nb["cells"]
        if c["cell_type"] == "code" and "import" in "".join(c["source"])
    )
    line = next(x for x in code.splitlines() if x.startswith(("from ", "import ")))
    assert line not in (out / f"{QUICK[0]}.html").read_text()
    assert "`" not in "".join(re.findall(r"<h2>(.*?)</h2>", (out / "index.html").read_text()))
    shown = tmp_path / "shown"
    assert cli_main(["report", "--notebooks-dir", str(figures / "notebooks"), "--out", str(shown),
                     "--show-inputs", "--no-api"]) == 0  # fmt: skip
    assert html_unescape(line) in html_unescape((shown / f"{QUICK[0]}.html").read_text())


def html_unescape(text: str) -> str:
    import html

    return html.unescape(re.sub(r"<[^>]+>", "", text))


def test_a_studys_notebooks_are_a_section_of_their_own_before_the_main_profile(report, tmp_path):
    """The report once listed only the main profile's notebooks, leaving out the study."""
    import shutil

    from paper_repro.report import build_report

    figures, _ = report
    src = tmp_path / "notebooks"
    shutil.copytree(figures / "notebooks", src)
    (src / "paper-hopper").mkdir()
    shutil.copy(src / f"{QUICK[0]}.ipynb", src / "paper-hopper" / f"{QUICK[0]}.ipynb")
    out = tmp_path / "site"
    pages = build_report(src, out, api=False)
    assert [p.page for p in pages][0] == f"paper-hopper/{QUICK[0]}.html"
    index = (out / "index.html").read_text()
    headings = re.findall(r'<h2 class="profile">(.*?)</h2>', index)
    assert len(headings) == 2 and headings[0].startswith("Profile paper-hopper: ")
    page = out / "paper-hopper" / f"{QUICK[0]}.html"
    assert '<a href="../index.html">' in page.read_text()
    src_js = re.search(r'<script src="([^"]*MathJax\.js)[^"]*"', page.read_text()).group(1)
    assert (page.parent / src_js).is_file()


def test_the_one_line_verdict_names_every_verdict_class():
    line = summary_line(
        "claims",
        {"verdict_counts": {"holds": 9, "does not hold": 6, "suggestive: holds": 200,
                            "suggestive: does not hold": 13, "undecided": 272}},
    )  # fmt: skip
    assert line.startswith("500 comparisons: 9 hold, 6 do not hold, 200 suggestive: holds, ")
    assert "13 suggestive: does not hold, 272 undecided" in line


def test_the_api_reference_documents_every_module_from_its_docstrings(tmp_path):
    from paper_repro.report import build_api_reference

    index = build_api_reference(tmp_path / "api")
    assert index.is_file()
    stats = (tmp_path / "api" / "paper_repro" / "analysis" / "stats.html").read_text()
    assert "effect_interval" in stats and "TOST" in stats  # a function and its docstring
    modules = {
        p.stem for p in (Path(__file__).resolve().parent.parent / "paper_repro").glob("*.py")
    }
    pages = {p.stem for p in (tmp_path / "api" / "paper_repro").glob("*.html")}
    assert modules - {"__init__", "__main__"} <= pages
    remote = re.findall(r'<(?:script|link)[^>]+(?:src|href)="(https?://[^"]+)"', stats)
    assert remote == []


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# Headless, offline: no background traffic of Chromium's own, every host name but 127.0.0.1
# (where the site is served) unresolvable and every other request sent to a closed port, so the
# page has only the files of the site to render from.
_OFFLINE = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
    "--proxy-server=http://127.0.0.1:9",
    "--proxy-bypass-list=127.0.0.1",
]


@contextlib.contextmanager
def _served(folder: Path):
    """``folder`` over HTTP on a free port of 127.0.0.1: its origin."""
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(folder))
    handler.log_message = lambda *a, **k: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def _chromium(url: str, tmp: Path) -> tuple[str, list[tuple[str, str]]]:
    """The DOM of the page at ``url`` after its scripts ran (MathJax included), and the
    (initiator, url) of every request Chromium started while loading it (its network log).
    Chromium's own background requests have no page as initiator."""
    log = tmp / "net.json"
    done = subprocess.run(
        [
            CHROMIUM,
            *_OFFLINE,
            f"--user-data-dir={tmp / 'profile'}",
            f"--log-net-log={log}",
            "--virtual-time-budget=30000",
            "--dump-dom",
            url,
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    text = log.read_text(errors="replace").rstrip().rstrip(",")
    data = json.loads(text if text.endswith("}") else text + "]}")
    start = data["constants"]["logEventTypes"]["URL_REQUEST_START_JOB"]
    requests = [
        (str(e["params"].get("initiator")), e["params"]["url"])
        for e in data["events"]
        if e["type"] == start and "url" in e.get("params", {})
    ]
    return done.stdout, requests


def _page_requests(requests: list[tuple[str, str]], origin: str) -> tuple[list[str], list[str]]:
    """(URLs the page asked for on its own origin, URLs it asked for anywhere else)."""
    mine = [u for i, u in requests if i == origin or u.startswith(origin)]
    away = [u for i, u in requests if i == origin and not u.startswith(origin)]
    return mine, away


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium here (Debian: apt install chromium)")
def test_in_an_offline_chromium_the_math_renders_and_no_request_leaves_the_machine(
    report, tmp_path
):
    _, out = report
    page = out / "theory_transition_bound.html"
    assert "$" in page.read_text()  # the page has TeX for MathJax to render
    with _served(out) as origin:
        dom, requests = _chromium(f"{origin}/{page.name}", tmp_path / "a")
        # A page that loads a script from a CDN is caught (the check can fail).
        (out / "cdn.html").write_text('<script src="https://cdn.example.org/x.js"></script>')
        try:
            _, bad = _chromium(f"{origin}/cdn.html", tmp_path / "b")
        finally:
            (out / "cdn.html").unlink()
    # MathJax ran: its rendered elements are there, and the TeX became its math scripts.
    assert 'class="MathJax' in dom or "MathJax_CHTML" in dom, dom[:2000]
    assert 'type="math/tex' in dom
    assert "Math Processing Error" not in dom  # every formula rendered (its fonts are there)
    mine, away = _page_requests(requests, origin)
    assert any("MathJax.js" in u for u in mine), mine
    assert away == [], away[:5]
    assert _page_requests(bad, origin)[1] == ["https://cdn.example.org/x.js"]
