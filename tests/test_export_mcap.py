"""`uadt-drake export LOG --mcap FILE`: read back with the mcap reader, every channel checked
against the log it came from."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.common.eigen_geometry import Quaternion

from uadt_drake.cli import main
from uadt_drake.apps.export import TOPICS, read_mcap
from uadt_drake.recording import load_session_log

from conftest import write_session


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A 0.8 s session that engages, moves and releases, exported with the CLI."""
    d = tmp_path_factory.mktemp("mcap")
    haptic = write_session(d / "s.csv", [dict(t=0.0, pedal=0), dict(t=0.2, vy=0.02, gripper=0.5, pedal=1),
                                         dict(t=0.6, pedal=0)])
    assert main(["sim", "--haptic", str(haptic), "--duration", "0.8", "--log", str(d / "s.npz")]) == 0
    assert main(["export", str(d / "s.npz"), "--mcap", str(d / "s.mcap")]) == 0
    return load_session_log(d / "s.npz"), read_mcap(d / "s.mcap"), d


def _seconds(stamp):
    return stamp.seconds + 1e-9 * stamp.nanos


def test_every_channel_is_there_with_a_message_per_sample(exported):
    log, messages, _ = exported
    assert set(messages) == set(TOPICS)
    n = len(log["t"])
    for topic in ("/tf", "/joint_states", "/rcm_error", "/pedal_gate"):
        assert len(messages[topic]) == n, topic
        np.testing.assert_allclose([time for time, _ in messages[topic]], np.round(log["t"] * 1e9), atol=1)
    assert len(messages["/safety_events"]) == len(log["events_t"]) >= 2  # engaged, released


def test_frame_transforms_are_the_logged_poses(exported):
    log, messages, _ = exported
    i = len(log["t"]) // 2
    _, tf = messages["/tf"][i]
    frames = {t.child_frame_id: t for t in tf.transforms}
    assert set(frames) == {"panda_link8", "forceps_tip", "rcm"}
    assert all(t.parent_frame_id == "world" for t in tf.transforms)
    assert _seconds(frames["forceps_tip"].timestamp) == pytest.approx(log["t"][i])

    def pose(t):
        q = t.rotation
        return RigidTransform(RotationMatrix(Quaternion(q.w, q.x, q.y, q.z)),
                              [t.translation.x, t.translation.y, t.translation.z])

    X_WF = pose(frames["forceps_tip"])
    np.testing.assert_allclose(X_WF.translation(), log["p_WF"][i], atol=1e-12)
    np.testing.assert_allclose(X_WF.rotation().matrix(), log["R_WF"][i], atol=1e-9)
    X_WR = pose(frames["rcm"])
    np.testing.assert_allclose(X_WR.translation(), log["p_W_rcm"], atol=1e-12)
    np.testing.assert_allclose(X_WR.rotation().matrix(), log["R_WC"], atol=1e-9)
    # The forceps hang off the flange: the flange-to-tip transform is the same rigid one at
    # every sample (the tool is welded to panda_link8).
    X_EF = [pose({t.child_frame_id: t for t in m.transforms}["panda_link8"]).inverse()
            @ pose({t.child_frame_id: t for t in m.transforms}["forceps_tip"]) for _, m in messages["/tf"][::20]]
    for X in X_EF[1:]:
        np.testing.assert_allclose(X.GetAsMatrix4(), X_EF[0].GetAsMatrix4(), atol=1e-9)
    assert 0.05 < np.linalg.norm(X_EF[0].translation()) < 0.6


def test_joint_states_rcm_error_pedals_and_events(exported):
    log, messages, _ = exported
    i = len(log["t"]) // 2
    joints = {j.name: j for j in messages["/joint_states"][i][1].joints}
    assert list(joints) == [f"panda_joint{k}" for k in range(1, 8)] + ["jaw"]
    np.testing.assert_allclose([joints[f"panda_joint{k}"].position for k in range(1, 8)], log["q"][i])
    np.testing.assert_allclose([joints[f"panda_joint{k}"].velocity for k in range(1, 8)], log["v"][i])
    assert joints["jaw"].position == log["jaw"][i]

    errors = [m for _, m in messages["/rcm_error"]]
    np.testing.assert_allclose([m["error_m"] for m in errors], log["rcm_error"])
    np.testing.assert_allclose([m["error_um"] for m in errors], 1e6 * log["rcm_error"])

    gate = [m for _, m in messages["/pedal_gate"]]
    assert [m["pedals_pressed"] for m in gate] == list(log["pedal"] > 0.5)
    modes = [m["gate_mode"] for m in gate]
    assert modes[0] == "idle" and "engaged" in modes
    assert all(m["gate_mode"] == "engaged" for m, p in zip(gate, log["gate_state"][:, 0]) if p == 1)

    events = [m for _, m in messages["/safety_events"]]
    assert [e.name for e in events] == list(log["events_kind"])
    assert [e.message for e in events] == list(log["events_cause"])
    np.testing.assert_allclose([_seconds(e.timestamp) for e in events], log["events_t"])


def test_metadata_and_a_log_without_what_the_export_needs(exported, tmp_path):
    from mcap.reader import make_reader

    log, _, d = exported
    with open(d / "s.mcap", "rb") as f:
        metadata = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert metadata["uadt_drake"]["scenario_yaml"] == str(log["scenario_yaml"])
    assert metadata["uadt_drake"]["uadt_drake_version"] == str(log["uadt_drake_version"])
    np.savez(tmp_path / "bad.npz", t=np.arange(3.0))
    assert main(["export", str(tmp_path / "bad.npz"), "--mcap", str(tmp_path / "bad.mcap")]) == 2
    assert not (tmp_path / "bad.mcap").exists()
