"""--meshcat: the scene, the robot, the forceps and the nominal RCM point are drawn."""

from pydrake.geometry import StartMeshcat

from uadt_drake.config import load_scenario
from uadt_drake.session import simulate
from uadt_drake.teleop import build_teleop_diagram


def test_meshcat_shows_robot_forceps_laryngoscope_and_rcm():
    meshcat = StartMeshcat()
    scenario = load_scenario("idle")
    teleop = build_teleop_diagram(scenario, meshcat=meshcat)
    simulate(teleop, 0.05)
    assert meshcat.web_url().startswith("http://")
    assert meshcat.HasPath("rcm/nominal_point")
    for model in ("panda", "forceps_ee", "forceps_jaw", "laryngoscope", "vocal_fold_phantom"):
        assert meshcat.HasPath(f"visualizer/{model}"), model


def test_meshcat_html_saves_the_recording_as_a_standalone_page(tmp_path, capsys):
    from uadt_drake.cli import main

    page = tmp_path / "run.html"
    assert main(["sim", "--scenario", "idle", "--duration", "0.1", "--log", str(tmp_path / "s.npz"),
                 "--meshcat-html", str(page)]) == 0
    assert str(page) in capsys.readouterr().out
    html = page.read_text()
    # StaticHtml: the scene and the recording embedded, nothing loaded from a server.
    assert html.lstrip().startswith("<!DOCTYPE html>") or "<html" in html[:200]
    assert 'id="embedded-json"' in html and "set_animation" in html
    assert "<script src=" not in html and "ws://localhost" not in html
    assert page.stat().st_mode & 0o044 == 0o044  # readable by others
