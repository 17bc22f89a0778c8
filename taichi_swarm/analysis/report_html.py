"""The report as one self-contained web page (`taichi-swarm report RUNS_DIR --html`): the
report's Markdown (report.py) rendered to HTML, every figure inlined as a PNG data URI, the
provenance of every data file, and the in-page replay of behaviour.h5 (replay.py). Nothing is
fetched when the page is viewed: no fonts, scripts or images from the network.
"""

from __future__ import annotations

import base64
import html
import json
import re
from pathlib import Path

import h5py

from ..study import fsio
from ..study.h5io import git_info, now

# the attributes of a data file that say what wrote it (study.h5io.provenance), as shown
PROVENANCE = (("package_version", "package"), ("git_commit", "commit"),
              ("backend_arch", "backend"), ("backend_device", "device"),
              ("taichi_version", "Taichi"), ("python_version", "Python"))  # fmt: skip

CSS = """
body { font: 15px/1.5 system-ui, sans-serif; max-width: 72em; margin: 1em auto; padding: 0 1em;
       color: #222; }
table { border-collapse: collapse; margin: .6em 0; font-variant-numeric: tabular-nums; }
th, td { border: 1px solid #ccc; padding: .2em .5em; }
th { background: #f3f3f3; }
img { max-width: 100%; height: auto; }
code { background: #f3f3f3; padding: 0 .2em; }
details pre { background: #f7f7f7; padding: .6em; overflow-x: auto; font-size: 12px; }
"""


def _attr(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _read_attrs(path: Path) -> dict[str, str] | None:
    try:
        with h5py.File(fsio.check_regular(path), "r") as f:
            return {k: _attr(f.attrs[k]) for k in f.attrs}
    except (OSError, ValueError):
        return None


def provenance_markdown(runs_dir: Path, run_files: list[Path]) -> str:
    """A table of what wrote the data: one row per re-test or recording file in runs_dir and
    one per distinct writer of the run files (package, commit, backend, versions)."""
    rows: list[tuple[str, dict]] = []
    writers: dict[tuple, list[str]] = {}
    for path in run_files:
        attrs = _read_attrs(path)
        if attrs is None:
            continue
        key = tuple(attrs.get(k, "?") for k, _ in PROVENANCE)
        writers.setdefault(key, []).append(path.relative_to(runs_dir).as_posix())
    for key, names in writers.items():
        label = f"{len(names)} run file{'s' if len(names) > 1 else ''}"
        rows.append((f"{label} ({names[0]}, …)" if len(names) > 1 else names[0],
                     dict(zip([k for k, _ in PROVENANCE], key, strict=True))))  # fmt: skip
    for path in sorted(runs_dir.glob("*.h5")):
        attrs = _read_attrs(path)
        if attrs is not None:
            rows.append((f"{path.name} ({attrs.get('created_time', '?')})", attrs))
    head = "| file | " + " | ".join(name for _, name in PROVENANCE) + " |"
    lines = [head, "|---|" + "---|" * len(PROVENANCE)]
    for name, attrs in rows:
        cells = [attrs.get(k, "") for k, _ in PROVENANCE]
        cells[1] = cells[1][:10] + (" (uncommitted changes)" if attrs.get("git_dirty") in
                                    (True, "True") else "")  # fmt: skip
        lines.append(f"| {name} | " + " | ".join(f"`{c}`" if c else "" for c in cells) + " |")
    return "\n".join(lines)


def _package_version() -> str:
    from .. import __version__

    return __version__


def _markdown_to_html(md: str) -> str:
    import markdown

    return markdown.markdown(md, extensions=["tables", "fenced_code"], output_format="html")


def page(title: str, md: str, images: dict[str, bytes], replay: dict | None = None,
         experiment_json: str | None = None) -> str:  # fmt: skip
    """The whole page: `md` rendered, each `![name](file.png)` of it inlined from `images`
    (file name -> PNG bytes), the replay (a `replay.replay_data` payload) after the behaviour
    section's table, and the experiment's JSON folded at the end."""
    from .replay import replay_fragment

    body = _markdown_to_html(md)

    def inline(m: re.Match) -> str:
        name = html.unescape(m.group(1))
        if name not in images:
            return m.group(0)
        data = base64.b64encode(images[name]).decode("ascii")
        return f'src="data:image/png;base64,{data}"'

    body = re.sub(r'src="([^"]+\.png)"', inline, body)
    if replay is not None and replay["arenas"]:
        block = ("<h2>Replay</h2><p>The best controller of each arena in its own arena, "
                 f"every {replay['every']}th controller period of the recording "
                 "(behaviour.h5).</p>" + replay_fragment(replay))  # fmt: skip
        at = body.find("<h2>Figures</h2>")
        body = body + block if at < 0 else body[:at] + block + body[at:]
    me = git_info()
    dirty = " with uncommitted changes" if me["git_dirty"] else ""
    body += (
        f"<p><small>Page written {now()} by taichi_swarm {_package_version()} at commit "
        f"<code>{me['git_commit'][:10]}</code>{dirty}.</small></p>"
    )
    if experiment_json is not None:
        pretty = json.dumps(json.loads(experiment_json), indent=1, sort_keys=True)
        body += ("<details><summary>experiment.json</summary><pre>"
                 f"{html.escape(pretty, quote=False)}</pre></details>")  # fmt: skip
    return (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{html.escape(title)}</title><style>{CSS}</style></head>"
        f"<body>{body}</body></html>\n"
    )


__all__ = ["page", "provenance_markdown"]
