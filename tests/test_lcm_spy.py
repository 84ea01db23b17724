"""The lcm-spy jar: the rebuilt Drake type sources have Drake's fingerprints, and the jar's
Java classes decode what this project and Drake's Python encode."""

import importlib.util
import subprocess

import numpy as np
from drake import lcmt_panda_status

from uadt_drake.cli import main
from uadt_drake.apps.lcm_spy_jar import DRAKE_TYPES, lcm_jar, lcm_sources
from uadt_drake.lcmtypes.uadt import lcmt_haptic_state
from uadt_drake.recording import find_lcm_tool

DECODE_JAVA = """
public class Decode {
    public static void main(String[] args) throws Exception {
        byte[] bytes = System.in.readAllBytes();
        if (args[0].equals("panda")) {
            drake.lcmt_panda_status s = new drake.lcmt_panda_status(bytes);
            System.out.println(s.num_joints + " " + s.joint_position[6] + " " + s.robot_utime);
        } else {
            uadt.lcmt_haptic_state h = new uadt.lcmt_haptic_state(bytes);
            System.out.println(h.utime + " " + h.twist[4] + " " + h.gripper);
        }
    }
}
"""


def test_rebuilt_drake_sources_have_drakes_fingerprints(tmp_path):
    sources = lcm_sources()
    for name in DRAKE_TYPES:
        (tmp_path / f"{name}.lcm").write_text(sources[f"drake_{name}.lcm"])
    subprocess.run([find_lcm_tool("lcm-gen"), "-p", "--ppath", str(tmp_path / "py"),
                    *[str(tmp_path / f"{name}.lcm") for name in DRAKE_TYPES]], check=True)
    for name in DRAKE_TYPES:
        drake_class = getattr(importlib.import_module(f"drake.{name}"), name)
        spec = importlib.util.spec_from_file_location(f"rebuilt_{name}", tmp_path / "py" / "drake" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        assert getattr(module, name)._get_packed_fingerprint() == drake_class._get_packed_fingerprint(), name


def test_jar_decodes_the_projects_and_drakes_messages(tmp_path, capsys):
    jar = tmp_path / "types.jar"
    assert main(["lcm-spy-jar", "--out", str(jar)]) == 0
    assert f"CLASSPATH={jar} lcm-spy" in capsys.readouterr().out
    (tmp_path / "Decode.java").write_text(DECODE_JAVA)
    classpath = f"{lcm_jar()}:{jar}:{tmp_path}"
    subprocess.run(["javac", "-cp", classpath, "-d", str(tmp_path), str(tmp_path / "Decode.java")], check=True)

    status = lcmt_panda_status()
    status.num_joints = 7
    status.joint_position = list(np.arange(7) * 0.1)
    for field in ("joint_position_desired", "joint_velocity", "joint_velocity_desired", "joint_acceleration_desired",
                  "joint_torque", "joint_torque_desired", "joint_torque_external"):
        setattr(status, field, [0.0] * 7)
    status.robot_utime = 123456
    haptic = lcmt_haptic_state()
    haptic.utime, haptic.twist, haptic.gripper = 42, [0, 0, 0, 0, 0.25, 0], 0.5

    def decode(kind, message):
        return subprocess.run(["java", "-cp", classpath, "Decode", kind], input=message.encode(),
                              capture_output=True, check=True).stdout.decode().split()

    assert decode("panda", status) == ["7", "0.6000000000000001", "123456"]
    assert decode("haptic", haptic) == ["42", "0.25", "0.5"]
