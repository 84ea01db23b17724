"""The rendered block-diagram check."""

import re
import shutil
import subprocess
import xml.etree.ElementTree as ElementTree

from uadt_drake.apps.diagram import DIAGRAMS_DIR, teleop_dot

# The blocks of the paper's Fig. 2 and the ports each must show.
FIG2_BLOCKS = {
    "haptic_source": ["V_in", "gripper_opening"],
    "pedal_source": ["pedal"],
    "pedal_gate": ["V_in", "pedal", "V_in_gated", "enabled"],
    "tool_kinematics": ["q", "X_WF", "X_WE"],
    "rcm_mapper": ["V_in", "X_WF", "enabled", "V_WC_C", "X_WC", "p_W_rcm", "rcm_error"],
    "ee_twist_transform": ["V_WC_C", "X_WC", "X_WE", "V_WE_E"],
    "cartesian_velocity_controller": ["V_WE_E", "q", "v_commanded"],
    "gripper_controller": ["gripper_opening", "jaw_position_desired"],
    "station": ["panda.velocity_commanded", "panda.position_measured",
                "gripper.position_commanded", "gripper.position_measured"],
}


def _blocks(dot_text):
    """name -> list of port labels, from the node tables of Drake's Graphviz text."""
    blocks = {}
    for node in re.findall(r"label=<\n<TABLE.*?</TABLE>\n>", dot_text, flags=re.S):
        name = re.search(r"name=(\S+)", node).group(1)
        blocks[name] = re.findall(r'PORT="[uy]\d+" BORDER="1"[^>]*>([^<]+)</TD>', node)
    return blocks


def test_committed_dot_matches_the_current_builder():
    committed = (DIAGRAMS_DIR / "teleop.dot").read_text()
    assert committed == teleop_dot(), "wiring changed: run `uadt-drake diagram` and commit diagrams/"


def test_every_block_of_fig2_appears_with_its_ports():
    blocks = _blocks(teleop_dot())
    for name, ports in FIG2_BLOCKS.items():
        assert name in blocks, f"{name} missing from the diagram"
        for port in ports:
            assert port in blocks[name], f"{name} lacks port {port}"


def test_every_system_is_named():
    for name in _blocks(teleop_dot()):
        assert not re.match(r"^(drake/|_)", name) and not name.isdigit(), name


def test_svg_is_rendered_by_graphviz_from_the_committed_dot():
    dot = shutil.which("dot")
    assert dot is not None, "Graphviz `dot` is required (README: apt-get install graphviz)"
    committed_svg = (DIAGRAMS_DIR / "teleop.svg").read_text()
    rendered = subprocess.run([dot, "-Tsvg"], input=(DIAGRAMS_DIR / "teleop.dot").read_bytes(),
                              capture_output=True, check=True).stdout.decode()
    root = ElementTree.fromstring(committed_svg.encode())
    assert root.tag.endswith("svg")
    texts = {t.text for t in root.iter() if t.tag.endswith("text")}
    for name in FIG2_BLOCKS:
        assert f"name={name}" in texts
    # Same graph as a fresh rendering (layout coordinates may differ between Graphviz builds).
    strip = lambda svg: sorted(re.findall(r"<title>(.*?)</title>", svg))
    assert strip(committed_svg) == strip(rendered)


def test_rendered_diagram_reads_at_page_width():
    """Laid out top to bottom in clusters, not Drake's 10:1 left-to-right chain."""
    root = ElementTree.fromstring((DIAGRAMS_DIR / "teleop.svg").read_bytes())
    width, height = (float(root.get(k).removesuffix("pt")) for k in ("width", "height"))
    assert 0.5 <= width / height <= 2.0, (width, height)
    dot_text = (DIAGRAMS_DIR / "teleop.dot").read_text()
    assert "rankdir=TB" in dot_text
    for cluster in ("cluster_surgeon", "cluster_controller", "cluster_patient"):
        assert cluster in dot_text
