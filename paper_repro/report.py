"""A browsable report: the executed notebooks as a static site (``paper-repro report``).

:func:`build_report` renders every executed notebook of a folder (by default
``build/notebooks/``, what the last ``make figures`` ran) with nbconvert into one HTML page
each, outputs included, and writes ``index.html``: per notebook its headline figure as a
thumbnail and one line from its summary (:func:`summary_line`). Open ``build/report/index.html``
in a browser; every link is relative, so the folder can be copied anywhere.

Each executed notebook names the figures folder it wrote into (its papermill parameters);
the headline figure is ``<figures>/<name>.png`` where there is one, otherwise the notebook's
first image, and the one-line verdict is read from ``<figures>/<name>_summary.json``.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from paper_repro.io import atomic_write, write_text_atomic
from paper_repro.notebooks import BUILD, NOTEBOOKS, REPO, notebook_runs

REPORT = REPO / "build" / "report"


@dataclass(frozen=True)
class Page:
    """One notebook of the report: its name, title, page, thumbnail (relative to the report
    folder, None without a figure), one-line summary, and how many error outputs it has."""

    name: str
    title: str
    page: str
    thumbnail: str | None
    line: str
    errors: int
    quick: bool


def _fmt(x: Any, digits: int = 3) -> str:
    if isinstance(x, bool) or x is None:
        return str(x)
    if isinstance(x, int):
        return f"{x:,}"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _theory_line(s: dict[str, Any]) -> str:
    parts = []
    rows = s.get("n_rows", s.get("cvar_lp", {}).get("n_rows"))
    if rows is not None:
        parts.append(f"{_fmt(rows)} cases, {_fmt(s.get('n_violations', 0))} violations")
    if s.get("max_identity_error") is not None:
        parts.append(f"identity to {s['max_identity_error']:.1e}")
    if s.get("smallest_constant") is not None and s.get("paper_constant") is not None:
        parts.append(
            f"smallest valid constant {_fmt(s['smallest_constant'])} "
            f"(paper {_fmt(s['paper_constant'])})"
        )
    if s.get("n_violations_literal_definition"):
        parts.append(
            f"fails on {s['n_violations_literal_definition']} with Definition 1 read literally"
        )
    lp = s.get("cvar_lp")
    if isinstance(lp, dict) and lp.get("max_error_dual") is not None:
        parts.append(
            f"LP and dual agree to {lp['max_error_dual']:.1e}; the literal Definition 1 "
            f"differs on {_fmt(lp.get('n_rows_literal_definition_differs'))}"
        )
    return "; ".join(parts)


def _runs_line(s: dict[str, Any]) -> str:
    bits = [f"{_fmt(s[k])} runs" for k in ("n_runs", "n_finished_runs", "n_policies") if k in s]
    bits += [str(s[k]) for k in ("seeds", "steps_per_run") if s.get(k)]
    return ", ".join(bits[:3])


KNOWN_VERDICTS = (
    "holds", "does not hold", "suggestive: holds", "suggestive: does not hold", "undecided",
)  # fmt: skip


def summary_line(name: str, summary: dict[str, Any]) -> str:
    """One line from a notebook's ``<name>_summary.json``: its verdict where it has one (the
    counts of verdicts, violations of a theorem, the selected configuration), else what made
    the figure (runs, seeds, steps)."""
    s = summary
    if "verdict_counts" in s:
        c = s["verdict_counts"]
        n = sum(c.values())
        where = s.get("caption") or ", ".join(
            str(x) for x in (s.get("parameters", {}).get("profile"), s.get("seeds")) if x
        )
        parts = [f"{c.get('holds', 0)} hold", f"{c.get('does not hold', 0)} do not hold"]
        parts += [f"{v} {k}" for k, v in c.items() if k.startswith("suggestive")]
        parts += [f"{c.get('undecided', 0)} undecided"]
        parts += [f"{v} {k}" for k, v in c.items() if k not in KNOWN_VERDICTS]
        return f"{n} comparisons: {', '.join(parts)} ({where})"
    if name.startswith("theory_"):
        return _theory_line(s)
    if "best_algo_ours" in s:
        best = ", ".join(f"{env} {'/'.join(a)}" for env, a in s["best_algo_ours"].items())
        return f"best-policy return, best per task: {best} ({_runs_line(s)})"
    if "selection" in s and "spread" in s:
        sel, spread = s["selection"], s["spread"]
        ppo = s.get("references_final_ret", {}).get("ppo")
        return (
            f"selected {sel['selected']}: final return {sel['mean']:.0f} (configurations "
            f"{spread['worst']:.0f}-{spread['best']:.0f}"
            + (f"; PPO {ppo:.0f}" if ppo is not None else "")
            + ")"
        )
    if "support" in s:
        cells = [
            f"{r['x']} {r['expected_and_significant']} of {r['cells']}"
            for r in s["support"]
            if "x" in r
        ]
        return "Spearman rho with the predicted sign and p < 0.05: " + ", ".join(cells)
    if "totals" in s:
        t = s["totals"]
        return (
            f"{_fmt(t.get('runs'))} runs, {_fmt(t.get('train_hours'))} h of training, "
            f"{_fmt(t.get('eval_hours'))} h of evaluation"
        )
    line = _runs_line(s)
    return line or s.get("caption", "")


def _first_heading(nb: Any) -> str | None:
    """The first level-1 heading of a markdown cell or of a markdown output (a notebook that
    draws several figures shows each figure's text as an output)."""
    for cell in nb.cells:
        texts = [cell.source] if cell.cell_type == "markdown" else []
        texts += [o.get("data", {}).get("text/markdown", "") for o in cell.get("outputs", [])]
        for text in texts:
            m = re.search(r"^#\s+(.+)$", "".join(text), flags=re.M)
            if m:
                return m.group(1).strip()
    return None


def _first_image(nb: Any) -> bytes | None:
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            if "image/png" in data:
                return base64.b64decode(data["image/png"])
    return None


def _error_outputs(nb: Any) -> int:
    return sum(
        out.get("output_type") == "error" for cell in nb.cells for out in cell.get("outputs", [])
    )


def _figures_dir(nb: Any, default: Path | None) -> Path | None:
    figures = nb.metadata.get("papermill", {}).get("parameters", {}).get("figures_dir")
    return Path(figures) if figures else default


MATHJAX = "mathjax"  # the report's own copy of MathJax 2.7 (jupyter-server-mathjax's files)
STUB_JS = "js/none.js"  # stands in for the CDN scripts a page does not need (require.js, mermaid)


def _copy_mathjax(out: Path) -> None:
    """MathJax into ``out/mathjax`` (once), and the empty stand-in script: the pages load
    nothing from the network, so their math renders offline."""
    import shutil

    import jupyter_server_mathjax

    if not (out / MATHJAX / "MathJax.js").is_file():
        src = Path(jupyter_server_mathjax.__file__).parent / "static"
        shutil.copytree(src, out / MATHJAX, dirs_exist_ok=True)
    if not (out / STUB_JS).is_file():
        write_text_atomic(out / STUB_JS, "/* not needed offline */\n")


def _render(nb: Any, title: str, depth: int = 0, show_inputs: bool = False) -> str:
    """One notebook as a page: inputs hidden unless ``show_inputs`` (a page reads like a paper
    section), every script local (``depth``: the page's folder level below the report's)."""
    from nbconvert import HTMLExporter

    up = "../" * depth
    exporter = HTMLExporter(
        template_name="lab",
        exclude_input=not show_inputs,
        exclude_input_prompt=True,
        exclude_output_prompt=True,
        mathjax_url=f"{up}{MATHJAX}/MathJax.js?config=TeX-AMS-MML_HTMLorMML-full,Safe",
        require_js_url=f"{up}{STUB_JS}",
        mermaid_js_url=f"{up}{STUB_JS}",
    )
    body, _ = exporter.from_notebook_node(nb, resources={"metadata": {"name": title}})
    # jupyter-server-mathjax ships MathJax's STIX-Web fonts only; MathJax's default TeX fonts
    # are missing, and every formula needing one of their glyphs (a prime, say) rendered as
    # "Math Processing Error". Read before MathJax starts, with the template's own config.
    fonts = (
        '<script type="text/x-mathjax-config">MathJax.Hub.Config({"HTML-CSS": '
        '{availableFonts: [], preferredFont: null, webFont: "STIX-Web", imageFont: null}});'
        "</script>\n"
    )
    body = re.sub(r'(<script src="[^"]*MathJax\.js)', lambda m: fonts + m.group(1), body, count=1)
    back = (
        '<nav style="padding:0.6em 1em;font-family:sans-serif">'
        f'<a href="{up}index.html">&larr; all notebooks</a></nav>'
    )
    return re.sub(r"(<body[^>]*>)", r"\1" + back, body, count=1)


def _order(paths: list[Path]) -> list[Path]:
    """Theory notebooks first, then the rest, as ``paper-repro figures`` runs them."""
    return sorted(paths, key=lambda p: (not p.stem.startswith("theory"), p.stem))


def _groups(src: Path) -> list[tuple[str, Path]]:
    """The folders of executed notebooks under ``src``, studies first: each profile's own
    folder (``src/<profile>/``, what ``paper-repro figures`` runs for the paper-budget and dose
    studies), in :data:`paper_repro.notebooks.PROFILE_FIGURES`' order then by name, and then
    ``src`` itself (the main profile)."""
    from paper_repro.notebooks import PROFILE_FIGURES

    subs = [d for d in sorted(src.iterdir()) if d.is_dir() and any(d.glob("*.ipynb"))]
    order = {name: i for i, name in enumerate(PROFILE_FIGURES)}
    subs.sort(key=lambda d: (order.get(d.name, len(order)), d.name))
    return [(d.name, d) for d in subs] + ([("", src)] if any(src.glob("*.ipynb")) else [])


def _profile_heading(profile: str, pages: list[Page]) -> str:
    """A section's heading: the profile and its description (from its profile file)."""
    from paper_repro.profiles import load_profile

    if not profile:
        named = {
            p.line.rsplit("(profile ", 1)[-1].split(",")[0] for p in pages if "(profile " in p.line
        }
        profile = next(iter(sorted(named)), "the main profile")
    try:
        description = load_profile(profile).description
    except (FileNotFoundError, ValueError):
        description = ""
    return f"Profile {profile}" + (f": {description}" if description else "")


def build_report(
    notebooks_dir: str | os.PathLike = BUILD,
    out: str | os.PathLike = REPORT,
    figures_dir: str | os.PathLike | None = None,
    show_inputs: bool = False,
    api: bool = True,
) -> list[Page]:
    """Render the executed notebooks of ``notebooks_dir`` into ``out``; returns the pages.

    Args:
        notebooks_dir: executed notebooks (``paper-repro figures`` writes them; the studies'
            in a folder per profile, ``<notebooks_dir>/<profile>/``).
        out: the report folder: ``index.html`` (the notebooks grouped by profile, the studies
            first), a page per notebook (``<profile>/<name>.html`` for a study's), ``thumbs/``,
            and a local MathJax (no page loads anything from the network).
        figures_dir: where to look for summaries and headline figures when a notebook does not
            name its figures folder (a notebook run without papermill parameters).
        show_inputs: show the code cells (hidden by default: a page reads like a section).
        api: also write the API reference of the package (``api/``, by pdoc, from the
            docstrings), linked from the index.

    Raises:
        FileNotFoundError: ``notebooks_dir`` holds no executed notebook.
    """
    import nbformat

    src, out = Path(notebooks_dir), Path(out)
    groups = _groups(src) if src.is_dir() else []
    if not groups:
        raise FileNotFoundError(
            f"no executed notebooks in {src}: run `make figures` (or `paper-repro figures`) "
            "first, or name their folder with --notebooks-dir"
        )
    _copy_mathjax(out)
    known = {p.stem for p in NOTEBOOKS.glob("*.ipynb")} | {r.name for r in notebook_runs()}
    sections: list[tuple[str, list[Page]]] = []
    for profile, folder in groups:
        pages = []
        prefix = f"{profile}/" if profile else ""
        for path in _order(list(folder.glob("*.ipynb"))):
            nb = nbformat.read(path, as_version=4)
            name = path.stem
            title = (_first_heading(nb) or name).replace("`", "")
            figures = _figures_dir(nb, Path(figures_dir) if figures_dir is not None else None)
            summary: dict[str, Any] = {}
            if figures is not None and (figures / f"{name}_summary.json").is_file():
                summary = json.loads((figures / f"{name}_summary.json").read_text())
            thumb = None
            headline = figures / f"{name}.png" if figures is not None else None
            image = (
                headline.read_bytes() if headline is not None and headline.is_file() else None
            ) or _first_image(nb)
            if image is not None:
                thumb = f"thumbs/{prefix}{name}.png"
                atomic_write(out / thumb, lambda p, b=image: p.write_bytes(b))
            page = f"{prefix}{name}.html"
            write_text_atomic(
                out / page, _render(nb, title, depth=1 if profile else 0, show_inputs=show_inputs)
            )
            quick = bool(summary.get("parameters", {}).get("quick", False))
            line = summary_line(name, summary) if summary else "no summary found"
            if name not in known:
                line = f"(not a notebook of this package) {line}"
            pages.append(Page(name, title, page, thumb, line, _error_outputs(nb), quick))
        sections.append((_profile_heading(profile, pages), pages))
    if api:
        build_api_reference(out / API)
    write_text_atomic(out / "index.html", _index(sections, src, api))
    return [p for _, pages in sections for p in pages]


API = "api"  # the report's API reference folder


def _modules() -> list[str]:
    """Every module of the package, subpackages' included (named one by one: a package's
    ``__all__`` would otherwise hide its modules from pdoc)."""
    import pkgutil

    import paper_repro

    names = ["paper_repro"]
    names += [m.name for m in pkgutil.walk_packages(paper_repro.__path__, "paper_repro.")]
    return sorted(n for n in names if not n.endswith("__main__"))


def build_api_reference(out: str | os.PathLike) -> Path:
    """The package's API reference as static HTML (pdoc, from the docstrings) in ``out``;
    returns its index page. Every module is imported, as pdoc documents live objects."""
    import pdoc

    out = Path(out)
    # pdoc refuses subprocesses during import; MuJoCo's GLFW binding starts one to ask its
    # library's version.
    before = os.environ.get("PDOC_ALLOW_EXEC")
    os.environ["PDOC_ALLOW_EXEC"] = "1"
    try:
        pdoc.render.configure(docformat="restructuredtext", footer_text="paper-repro-cppo")
        with warnings.catch_warnings():
            # Every module is named on purpose (see _modules); pdoc's walk of a package finds
            # some of them again and warns once per module that it documents it once.
            warnings.filterwarnings("ignore", message="The module specification .* adds a module")
            pdoc.pdoc(*_modules(), output_directory=out)
    finally:
        if before is None:
            os.environ.pop("PDOC_ALLOW_EXEC", None)
        else:
            os.environ["PDOC_ALLOW_EXEC"] = before
    return out / "index.html"


def _card(p: Page) -> str:
    img = (
        f'<a href="{html.escape(p.page)}"><img src="{html.escape(p.thumbnail)}" '
        f'alt="{html.escape(p.name)}"></a>'
        if p.thumbnail
        else '<div class="noimg">no figure</div>'
    )
    badges = ""
    if p.quick:
        badges += ' <span class="badge quick">quick run</span>'
    if p.errors:
        badges += f' <span class="badge error">{p.errors} error output(s)</span>'
    return (
        f'<div class="card">{img}<h2><a href="{html.escape(p.page)}">'
        f"{html.escape(p.title)}</a>{badges}</h2>"
        f'<p class="name">{html.escape(p.name)}</p><p>{html.escape(p.line)}</p></div>'
    )


def _index(sections: list[tuple[str, list[Page]]], src: Path, api: bool = False) -> str:
    n = sum(len(pages) for _, pages in sections)
    api_link = (
        f'<p><a href="{API}/paper_repro.html">The API reference</a> of the package (every module,'
        " from its docstrings).</p>"
        if api
        else ""
    )
    body = "\n".join(
        f'<h2 class="profile">{html.escape(heading)}</h2>\n<div class="grid">\n'
        + "\n".join(_card(p) for p in pages)
        + "\n</div>"
        for heading, pages in sections
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>paper-repro-cppo: the notebooks</title>
<style>
body {{ font-family: sans-serif; margin: 2em; color: #222; }}
.grid {{ display: grid; grid-template-columns: repeat(auto-fill, minmax(320px, 1fr)); gap: 1.2em; }}
.card {{ border: 1px solid #ddd; border-radius: 6px; padding: 0.8em; }}
.card img {{ width: 100%; height: 200px; object-fit: contain; background: #fafafa; }}
.card h2 {{ font-size: 1.05em; margin: 0.5em 0 0.2em; }}
h2.profile {{ margin-top: 1.6em; border-bottom: 1px solid #ccc; padding-bottom: 0.2em; }}
.name {{ font-family: monospace; color: #666; margin: 0; }}
.noimg {{ height: 200px; display: flex; align-items: center; justify-content: center;
         background: #f3f3f3; color: #888; }}
.badge {{ font-size: 0.75em; padding: 0.1em 0.4em; border-radius: 3px; color: white; }}
.quick {{ background: #b2182b; }} .error {{ background: #000; }}
</style></head><body>
<h1>paper-repro-cppo: the notebooks</h1>
<p>{n} executed notebooks in {len(sections)} profile(s), the studies first (each page has its
outputs; code hidden); from <code>{html.escape(src.name)}/</code>. Click a figure for its
notebook.</p>
{api_link}
{body}
</body></html>
"""
