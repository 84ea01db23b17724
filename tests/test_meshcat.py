"""--meshcat: the scene, the robot, the forceps and the nominal RCM point are drawn."""

from pydrake.geometry import StartMeshcat

from uadt_drake.scenario import load_scenario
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
