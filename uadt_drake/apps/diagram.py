"""The rendered block diagram: ``diagrams/teleop.dot`` and ``diagrams/teleop.svg``.

Drake's Graphviz text lays the Diagram out left to right, which for this chain is about
10:1 (4486 x 426 pt), unreadable at a page's width. ``teleop_dot`` lays it out top to
bottom in three clusters, the surgeon's side (the ``*_source`` blocks), the controller
(every other block) and the patient side (the station, its feedback edges not ranking it),
so it reads down the page
(tests/test_diagram.py checks the rendered aspect ratio)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from uadt_drake.config import PACKAGE_DIR, load_scenario
from uadt_drake.teleop import build_teleop_diagram

DIAGRAMS_DIR = PACKAGE_DIR.parent / "diagrams"
_SYSTEM_ID = re.compile(r"(digraph _|cluster|\bs)(\d+)")
_EDGE = re.compile(r"^s\d+:\S+ -> s\d+:\S+")
_NODE = re.compile(r"^s\d+ \[shape=none.*?^>\];\n", flags=re.S | re.M)
CLUSTERS = (("surgeon", "surgeon's side (input devices)"), ("controller", "controller"),
            ("patient", "patient side (station: Panda, jaw motor, scene)"))


def default_out_dir() -> Path:
    """``diagrams/`` of the checkout the package runs from, else the current folder (an
    installed wheel has no checkout, and its site-packages is no place for output)."""
    if (PACKAGE_DIR.parent / ".git").exists() and DIAGRAMS_DIR.is_dir():
        return DIAGRAMS_DIR
    return Path.cwd()


def _cluster_of(node: str) -> str:
    name = re.search(r"name=(\S+)", node).group(1)
    return "patient" if name == "station" else "surgeon" if name.endswith("_source") else "controller"


def _layout_top_to_bottom(text: str) -> str:
    """Drake's text with ``rankdir=TB`` and the block nodes moved into CLUSTERS."""
    nodes = _NODE.findall(text)
    groups = {key: [n for n in nodes if _cluster_of(n) == key] for key, _ in CLUSTERS}
    body = _NODE.sub("", text)
    clusters = "".join(
        f"subgraph cluster_{key} {{\nlabel=\"{label}\"\ncolor=grey\nstyle=rounded\n" + "".join(groups[key]) + "}\n"
        for key, label in CLUSTERS if groups[key])
    marker = "subgraph cluster0subsystems {\ncolor=white\nlabel=\"\"\n"
    if marker not in body:
        raise RuntimeError("Drake's Graphviz text changed: no subsystems cluster to lay out")
    # The station's outputs feed back to the controller: they do not rank it, so it sits below.
    station = [re.match(r"s\d+", n).group(0) for n in groups["patient"]]
    body = "\n".join(line + " [constraint=false]" if _EDGE.match(line) and line.split(":")[0] in station
                     else line for line in body.split("\n"))
    # ... and an invisible edge from each controller block puts it below all of them.
    controller = [re.match(r"s\d+", n).group(0) for n in groups["controller"]]
    below = "".join(f"{c} -> {p} [style=invis]\n" for c in controller for p in station)
    body = body[:body.rindex("}")] + below + "}\n"
    return body.replace("rankdir=LR", "rankdir=TB", 1).replace(marker, marker + clusters, 1)


def teleop_dot(scenario_name: str = "default") -> str:
    """Graphviz text of the teleoperation Diagram (without the session loggers), made to
    depend on the wiring only: Drake's run-dependent system ids are renumbered in order of
    appearance and the edges, which Drake lists in no fixed order, are sorted."""
    teleop = build_teleop_diagram(load_scenario(scenario_name), log=False)
    text = teleop.diagram.GetGraphvizString(max_depth=1)
    ids: dict[str, str] = {}

    def renumber(match: re.Match) -> str:
        return match.group(1) + ids.setdefault(match.group(2), str(len(ids)))

    lines = _SYSTEM_ID.sub(renumber, text).splitlines()
    edges = sorted(line for line in lines if _EDGE.match(line))
    edge_iter = iter(edges)
    text = "\n".join(next(edge_iter) if _EDGE.match(line) else line for line in lines) + "\n"
    return _layout_top_to_bottom(text)


def render_svg(dot_text: str, svg_path: Path) -> Path:
    dot = shutil.which("dot")
    if dot is None:
        raise RuntimeError("Graphviz's `dot` is not installed (Debian: apt-get install graphviz)")
    subprocess.run([dot, "-Tsvg", "-o", str(svg_path)], input=dot_text.encode(), check=True)
    return svg_path


def write_diagrams(out_dir: Path = DIAGRAMS_DIR) -> tuple[Path, Path]:
    """Writes ``teleop.dot`` and ``teleop.svg`` into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    text = teleop_dot()
    dot_path = out_dir / "teleop.dot"
    dot_path.write_text(text)
    return dot_path, render_svg(text, out_dir / "teleop.svg")


def main(args) -> int:
    """``uadt-drake diagram [--out DIR]``."""
    dot_path, svg_path = write_diagrams(Path(args.out) if args.out else default_out_dir())
    print(f"wrote {dot_path} and {svg_path}")
    return 0
