"""The rendered block diagram: ``diagrams/teleop.dot`` and ``diagrams/teleop.svg``."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from uadt_drake.scenario import PACKAGE_DIR, load_scenario
from uadt_drake.teleop import build_teleop_diagram

DIAGRAMS_DIR = PACKAGE_DIR.parent / "diagrams"
_SYSTEM_ID = re.compile(r"(digraph _|cluster|\bs)(\d+)")
_EDGE = re.compile(r"^s\d+:\S+ -> s\d+:\S+")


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
    return "\n".join(next(edge_iter) if _EDGE.match(line) else line for line in lines) + "\n"


def render_svg(dot_text: str, svg_path: Path) -> Path:
    dot = shutil.which("dot")
    if dot is None:
        raise RuntimeError("Graphviz's `dot` is not installed (Debian: apt-get install graphviz)")
    subprocess.run([dot, "-Tsvg", "-o", str(svg_path)], input=dot_text.encode(), check=True)
    return svg_path


def write_diagrams(out_dir: Path = DIAGRAMS_DIR) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    text = teleop_dot()
    dot_path = out_dir / "teleop.dot"
    dot_path.write_text(text)
    return dot_path, render_svg(text, out_dir / "teleop.svg")
