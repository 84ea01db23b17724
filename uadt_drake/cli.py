"""The ``uadt-drake`` command line; a thin layer over the library.

    uadt-drake sim [--scenario NAME_OR_FILE] [--haptic FILE.csv] [--duration S]
                   [--log FILE.npz] [--meshcat] [--meshcat-html FILE.html]
    uadt-drake sim --interactive [--scenario NAME_OR_FILE] [--host ADDR] [--port N] [--duration S]
    uadt-drake diagram [--out DIR]
    uadt-drake export LOG --mcap FILE.mcap
    uadt-drake lcm-spy-jar [--out FILE.jar]
    uadt-drake bench [--scenario NAME] [--scenario-text YAML] [--duration S] [--json FILE]
    uadt-drake bench --console [--scenario-text YAML] [--duration S] [--load N] [--browser-cpus LIST] [--json FILE]
    uadt-drake bench --run [--scenario-text YAML] [--duration S] [--load N] [--code DIR] [--json FILE]
    uadt-drake bench --sweep [SPEC.yaml] [--json FILE]
    uadt-drake bench --framework [--duration S] [--json FILE]
    uadt-drake run --scenario FILE [--duration S] [--log FILE.npz] [--record-lcm FILE]
    uadt-drake panda-sim-driver [--scenario NAME] [--lcm-url URL] [--duration S]
    uadt-drake faults [NAME ...]
    uadt-drake franka-desk-ee [--json FILE]
    uadt-drake register --scenario FILE.yaml --out FILE.yaml [--points N]
    uadt-drake analyze emg|sus|ueq FILES... [--out DIR]
    uadt-drake replay LOG [--out FILE] [--scenario NAME_OR_FILE]
    uadt-drake experiment stability [--participants N] [--out DIR] [--seed N] [--quick] [--feedback]
                                    [--ablation] [--serial | --workers N | --address ADDR]
    uadt-drake experiment sweep SPEC.yaml [--out DIR] [--serial | --workers N | --address ADDR]
                                [--retry-failed] [--bench]
    uadt-drake surgeon-bridge [--scenario FILE] [--haptic omega|FILE.csv|zero] [--pedals serial:PORT|...] [--lcm-url URL]
    uadt-drake docs [--open] [--out DIR]

This module only parses; each subcommand runs in its own module of uadt_drake/apps/ (``sim``
in apps/sim.py, ``panda-sim-driver`` in apps/panda_sim_driver.py, ...), as ``main(args)``.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import re
import sys
from pathlib import Path

import uadt_drake
from uadt_drake import stopping
from uadt_drake.arguments import (bounded, duration, lcm_url, output_file, output_file_in_existing_folder,  # standard library
                                  output_folder)

# Only the standard library is imported here, so `uadt-drake --help` answers at once; each
# command's module (uadt_drake.apps.MODULE) is imported, with pydrake and the rest of the
# project, when it runs.
PACKAGE_DIR = Path(uadt_drake.__file__).resolve().parent


def _scenario_names() -> list[str]:
    """The named scenarios of uadt_drake/scenarios.yaml (its top-level keys, less the hidden
    ``.anchors``), read without the YAML loader (tests/test_cli.py checks they are
    ``scenario.scenario_names()``)."""
    text = (PACKAGE_DIR / "scenarios.yaml").read_text()
    return [name for name in re.findall(r"^([A-Za-z_][\w-]*):", text, flags=re.M)]


def _fault_rows() -> list[tuple[str, str]]:
    """(name, what is injected) of each row of ``faults.FAULTS``, read from the source (ast)
    without importing it (importing the rigs takes seconds): the description each row
    function hands on with its name (the first call whose first two arguments are strings:
    ``_evaluate(NAME, DESCRIPTION, ...)``, ``_fixture_row``, ``_refused``), else its
    docstring's first line."""
    tree = ast.parse((PACKAGE_DIR / "validation" / "faults.py").read_text())

    def description(function: ast.FunctionDef) -> str:
        for node in ast.walk(function):
            if (isinstance(node, ast.Call) and len(node.args) > 1
                    and all(isinstance(a, ast.Constant) and isinstance(a.value, str) for a in node.args[:2])):
                return node.args[1].value
        return (ast.get_docstring(function) or "").split("\n")[0]

    docs = {node.name: description(node) for node in tree.body if isinstance(node, ast.FunctionDef)}
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "FAULTS" for t in node.targets):
            return [(key.value, docs.get(getattr(value, "id", ""), ""))
                    for key, value in zip(node.value.keys, node.value.values)]
    return []


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Appends an option's default to its help unless the help already says it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.default is None or action.default is False
                or action.default == argparse.SUPPRESS or not action.option_strings):
            return text
        return f"{text} (default: {action.default})"


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)


class _Version(argparse.Action):
    """``--version``: the package version and, in a git checkout, the commit."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from uadt_drake.log_metadata import git_commit

        commit = git_commit()
        print(f"uadt-drake {uadt_drake.__version__}" + (f" (git {commit})" if commit else ""))
        parser.exit()


def make_parser() -> argparse.ArgumentParser:
    """The command line. A subcommand is a block here: ``sub.add_parser(NAME, help=...)``,
    its options, each with help text (the formatter appends a non-empty default), and
    ``set_defaults(app=MODULE)``; ``uadt_drake.apps.MODULE.main(args)`` runs it (imported only
    then) and returns the exit code (tests/test_cli.py checks every option's help and
    ``--help``'s imports)."""
    parser = _Parser(prog="uadt-drake", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action=_Version, help="print the version (and git commit) and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    sim = sub.add_parser("sim", help="simulate a teleoperation session, write its log and plot")
    sim.add_argument("--scenario", default=None,
                     help=f"a name ({', '.join(_scenario_names())}), FILE.yaml or FILE.yaml:NAME "
                          "(default: 'default', or 'interactive' with --interactive)")
    sim.add_argument("--scenario-text", metavar="YAML", help="fields to override, as YAML, e.g. '{mapping: {alpha_t: 0.1}, duration: 4}' (checked as a scenario file is; default: none)")
    sim.add_argument("--haptic", metavar="FILE.csv",
                     help="haptic CSV (t,vx,vy,vz,wx,wy,wz,gripper,pedal) to replay (default: the scenario's)")
    sim.add_argument("--duration", type=duration, metavar="S", help="simulated time in s (default: the scenario's)")
    sim.add_argument("--log", default="out/session.npz", metavar="FILE.npz",
                     help="session log (.npz); the plot goes beside it (.png)")
    sim.add_argument("--meshcat", action="store_true",
                     help="show the run in Meshcat from the exoscope's view, in real time; waits for Enter")
    sim.add_argument("--meshcat-html", metavar="FILE.html", type=output_file,
                     help="save the run's Meshcat recording as one standalone page (default: none)")
    sim.add_argument("--interactive", action="store_true",
                     help="drive the simulation from a web browser, in real time, until Ctrl-C; prints the URL")
    sim.add_argument("--port", type=bounded(0, 65535, whole=True), default=0, help="with --interactive: the console's port (default: any free)")
    sim.add_argument("--host", default="localhost",
                     help="with --interactive: where the console and Meshcat listen: localhost (default, this "
                          "machine only), 0.0.0.0 (every interface: another machine, a container's host) "
                          "or an interface's address")
    sim.set_defaults(app="sim")
    diagram = sub.add_parser("diagram", help="write the block diagram: teleop.dot and teleop.svg")
    diagram.add_argument("--out", metavar="DIR", type=output_folder,
                         help="output folder (default: diagrams/ of the checkout the package runs from, "
                              "else the current folder)")
    diagram.set_defaults(app="diagram")
    run = sub.add_parser("run", help="run the Diagram on the scenario's devices, in real time")
    run.add_argument("--scenario", required=True, help="a hardware scenario: NAME, FILE.yaml or FILE.yaml:NAME")
    run.add_argument("--scenario-text", metavar="YAML", help="fields to override, as YAML, e.g. '{mapping: {alpha_t: 0.1}, duration: 4}' (checked as a scenario file is; default: none)")
    run.add_argument("--duration", type=duration, metavar="S", help="stop after S s (default: until Ctrl-C)")
    run.add_argument("--log", default="out/run.npz", metavar="FILE.npz", help="session log (.npz)")
    run.add_argument("--record-lcm", metavar="FILE", type=output_file,
                     help="also record the run's LCM traffic with lcm-logger into this file (default: none)")
    run.add_argument("--lockstep-origin-us", type=bounded(0, 2 ** 62, "us", whole=True), default=None, metavar="U",
                     help="tests: stamp the Panda's commands with U + the Diagram's time (epoch us) instead of the "
                          "wall clock, for panda-sim-driver --lockstep-origin-us U (default: none, the wall clock)")
    run.add_argument("--realtime-rate", type=bounded(0.05, 1.0), default=1.0, metavar="R",
                     help="pace the Diagram at R times real time; below 1 only with --lockstep-origin-us or a "
                          "simulated arm (a real arm runs each command for a control period of the wall clock); "
                          "for a rig whose stand-ins share a small machine (default: 1)")
    run.set_defaults(app="run")
    driver = sub.add_parser("panda-sim-driver",
                            help="a simulated Panda answering on LCM as drake-franka-driver does")
    driver.add_argument("--scenario", default="default", help="scene and starting posture")
    driver.add_argument("--lcm-url", type=lcm_url, help="LCM URL (default: udpm://239.255.76.67:7667?ttl=0)")
    driver.add_argument("--command-channel", default="PANDA_COMMAND", help="channel of lcmt_panda_command")
    driver.add_argument("--status-channel", default="PANDA_STATUS", help="channel of lcmt_panda_status")
    driver.add_argument("--expire-sec", type=bounded(0.001, 10.0, "s"), default=0.02,
                        help="a command whose utime is this far from the driver's clock gives zero velocity (s; "
                             "the bring-up's --expire_sec; drake-franka-driver's own default is 0.1)")
    driver.add_argument("--latch", action="store_true", help="hold the previous command while none is held")
    driver.add_argument("--low-pass-freq", type=bounded(1.0, 1000.0, "Hz"), default=30.0,
                        help="libfranka's low-pass cutoff (Hz; 1000: libfranka's kMaxCutoffFrequency, no filter)")
    driver.add_argument("--lockstep-origin-us", type=bounded(0, 2 ** 62, "us", whole=True), default=None,
                        help="tests: the driver's clock starts here (epoch us) and follows the command stamps "
                             "(default: none, the wall clock)")
    driver.add_argument("--control-mode", default="velocity", choices=["velocity", "status_only"],
                        help="the driver's --control_mode (status_only: the arm can be hand-guided)")
    driver.add_argument("--hand-channel", help="status_only: lcmt_panda_command messages whose joint_position "
                                               "is where a hand guides the arm (kGuiding) (default: none)")
    driver.add_argument("--realtime-priority", type=bounded(0, 99, whole=True), default=None, metavar="N",
                        help="SCHED_FIFO priority of the process (0: an ordinary process, for a stand-in that "
                             "shares a small machine with the run it serves; default: the scenario's realtime "
                             "section, priority 80)")
    driver.add_argument("--duration", type=duration, metavar="S", help="stop after S s (default: until Ctrl-C)")
    driver.set_defaults(app="panda_sim_driver")
    register = sub.add_parser("register", help="register the laryngoscope entrance: touch its rim with the "
                                               "hand-guided forceps tip, a pedal press per point")
    register.add_argument("--scenario", required=True, help="a hardware scenario file (FILE.yaml)")
    register.add_argument("--out", required=True, type=output_file_in_existing_folder, help="the scenario overlay to write (the scenario plus the entrance)")
    register.add_argument("--points", type=bounded(4, 1000, whole=True), default=4, help="touches to capture (at least 4)")
    register.add_argument("--timeout", type=duration, default=300.0, help="give up after S s")
    register.set_defaults(app="register")
    desk = sub.add_parser("franka-desk-ee", help="the forceps end-effector's mass, centre of mass, inertia and "
                                                  "flange-to-tip transform, as Franka Desk asks for them")
    desk.add_argument("--json", metavar="FILE", type=output_file, help="also write them to this JSON file (default: none)")
    desk.set_defaults(app="franka_desk_ee")
    bridge = sub.add_parser("surgeon-bridge", add_help=False,
                            help="surgeon side: publish the Omega.7 (or a CSV) and the pedals over LCM "
                                 "(uadt-drake surgeon-bridge --help)")
    bridge.set_defaults(app="surgeon_bridge")  # main() hands it its arguments unparsed
    analyze = sub.add_parser("analyze", help="study analysis of real or example data: emg | sus | ueq")
    analyze.add_argument("what", choices=["emg", "sus", "ueq"], help="which analysis")
    analyze.add_argument("files", nargs="+", help="emg: <participant>_<freehand|teleoperated>.csv files "
                                                  "(Myo, 8 channels); sus/ueq: one questionnaire CSV")
    analyze.add_argument("--out", default="out/analysis", metavar="DIR", type=output_folder,
                         help="output folder for the CSV summary and figures")
    analyze.add_argument("--normalisation", default="participant_max",
                         choices=["participant_max", "channel_max", "none"], help="emg: per-channel normalisation")
    analyze.set_defaults(app="analyze")
    replay = sub.add_parser("replay", help="feed a recorded haptic/pedal stream back through the Diagram "
                                           "and compare with the recording")
    replay.add_argument("log", help="a session log (.npz) written by sim or run")
    replay.add_argument("--out", metavar="FILE.npz", type=output_file, help="replayed log (default: LOG_replay.npz)")
    replay.add_argument("--scenario", default=None,
                        help="NAME_OR_FILE to replay on (default: the scenario the log carries)")
    replay.set_defaults(app="replay")
    export = sub.add_parser("export", help="convert a session log for other viewers: MCAP for Foxglove")
    export.add_argument("log", help="a session log (.npz) written by sim, run or replay")
    export.add_argument("--mcap", required=True, metavar="FILE.mcap", type=output_file,
                        help="write an MCAP file with Foxglove schemas (transforms, joints, RCM error, "
                             "pedals and gate, safety events)")
    export.set_defaults(app="export")
    spy = sub.add_parser("lcm-spy-jar", help="the project's LCM types (uadt and drake-franka-driver's) "
                                             "compiled for lcm-spy")
    spy.add_argument("--out", default="out/uadt_lcmtypes.jar", metavar="FILE.jar", type=output_file, help="the jar to write")
    spy.set_defaults(app="lcm_spy_jar")
    experiment = sub.add_parser("experiment", help="the paper's experiments in simulation (stability) and "
                                                   "sweeps of runs over scenario fields (sweep SPEC.yaml)")
    experiment.add_argument("which", choices=["stability", "sweep"], help="which experiment")
    experiment.add_argument("spec", nargs="?", metavar="SPEC.yaml",
                            help="sweep: the sweep spec (uadt_drake/validation/sweep.py says its form)")
    experiment.add_argument("--participants", type=bounded(1, 10000, whole=True), default=10, metavar="N", help="simulated participants")
    experiment.add_argument("--out", default=None, metavar="DIR", type=output_folder,
                            help="output folder (default: out/stability, or out/sweep for a sweep, whose table "
                                 "is DIR/SPEC.csv)")
    experiment.add_argument("--seed", type=bounded(0, 2 ** 32 - 1, whole=True), default=0, help="seed of the participants' tremor and speed")
    experiment.add_argument("--quick", action="store_true", help="two protrusions, short holds (for a try-out)")
    experiment.add_argument("--feedback", action="store_true",
                            help="a third condition: the hand on the Omega.7 with the haptic feedback on")
    experiment.add_argument("--ablation", action="store_true",
                            help="stability: also tremor off, pedals held through the grasp, alpha_t 0.1-1, the "
                                 "pivot alone, and the tracker's jitter from 0 to 0.3 mm (10 closed-loop runs a "
                                 "participant)")
    experiment.add_argument("--serial", action="store_true", help="run in this process, one run after another")
    experiment.add_argument("--workers", type=bounded(1, 4096, whole=True), default=None, metavar="N",
                            help="worker processes of the local cluster (default: one per core)")
    experiment.add_argument("--address", default=None, metavar="ADDR",
                            help="a Dask scheduler to run on, e.g. tcp://HOST:8786 (default: a local cluster)")
    experiment.add_argument("--retry-failed", action="store_true", help="run again the runs the table has as failed")
    experiment.add_argument("--bench", action="store_true",
                            help="sweep: run the spec serially and on all cores into fresh tables, check they are "
                                 "identical, and report runs per minute of each")
    experiment.set_defaults(app="experiment")
    rows = _fault_rows()
    faults = sub.add_parser("faults", help="run the fault-injection suite and print its table",
                            epilog="rows:\n" + "\n".join(f"  {name:20s} {doc}" for name, doc in rows))
    faults.add_argument("only", nargs="*", metavar="NAME", help="fault rows to run (default: all, listed below)")
    faults.set_defaults(app="faults")
    docs = sub.add_parser("docs", help="build the documentation site (docs/) into out/docs, warnings as errors")
    docs.add_argument("--out", default="out/docs", metavar="DIR", help="the site's folder")
    docs.add_argument("--open", action="store_true", help="open the built site in a web browser")
    docs.add_argument("--quiet", action="store_true", help="print only warnings and errors")
    docs.set_defaults(app="docs")
    bench = sub.add_parser("bench", help="controller tick time, real-time factors, RCM error")
    bench.add_argument("--scenario", default="default", help="scenario to measure: NAME, FILE.yaml or FILE.yaml:NAME")
    bench.add_argument("--duration", type=duration, metavar="S",
                       help="simulated time in s (default: the scenario's; with --console 20)")
    bench.add_argument("--scenario-text", metavar="YAML",
                       help="fields of the scenario to override, as YAML, e.g. '{panda: !SimPanda {}}' "
                            "(with --console: of the console's scenario, interactive; with --run: given to "
                            "`uadt-drake run`, e.g. '{robot: {control_period: 0.002}}'; default: none)")
    bench.add_argument("--json", metavar="FILE", type=output_file, help="also write the figures to this JSON file (default: none)")
    bench.add_argument("--console", action="store_true",
                       help="instead: the browser console under headless Chromium (post round trip, input age, "
                            "real-time rate); needs Playwright and Chromium")
    bench.add_argument("--run", action="store_true",
                       help="instead: the real-time rate of `uadt-drake run` against `uadt-drake panda-sim-driver`, "
                            "both as separate processes (default --duration 10)")
    bench.add_argument("--load", type=bounded(0, 64, whole=True), default=0, metavar="N",
                       help="with --run or --console: N CPU-bound processes run beside what is measured")
    bench.add_argument("--browser-cpus", metavar="LIST",
                       help="with --console: the CPUs the browser may run on, e.g. 1 or 0,1 (with the scenario's "
                            "realtime.cpus to keep the simulation on the others; default: every CPU)")
    bench.add_argument("--code", metavar="DIR",
                       help="with --run: measure the run and driver of another checkout DIR (to compare commits; "
                            "default: this one)")
    bench.add_argument("--sweep", nargs="?", const=str(PACKAGE_DIR / "sweeps" / "bench.yaml"), default=None,
                       metavar="SPEC.yaml",
                       help="instead: the sweep's benchmark (default spec uadt_drake/sweeps/bench.yaml) serially "
                            "and on every core: runs per minute of each, their ratio, and whether the two tables "
                            "are identical (tables in out/sweep_bench)")
    bench.add_argument("--framework", action="store_true",
                       help="instead: what pydrake's framework alone costs a tick (the controller chain's "
                            "structure and two leaner ones, with bodies that do no work) against the "
                            "kinematics floor (default --duration 2)")
    bench.set_defaults(app="bench")
    return parser


def _user_errors() -> tuple[type, ...]:
    """The errors that mean bad input (exit code 2, one line), from the modules loaded so far."""
    found = []
    for module, name in (("uadt_drake.config", "ScenarioError"), ("uadt_drake.arguments", "ArgumentError"),
                         ("uadt_drake.systems.haptic_source", "HapticScriptError")):
        if module in sys.modules:
            found.append(getattr(sys.modules[module], name))
    return tuple(found)


def main(argv=None) -> int:
    """Runs a command; returns its exit code. SIGINT, SIGTERM and SIGHUP are handled from the
    first line on (uadt_drake.stopping): a command stopped by one exits 128 + its number.
    As the program (``argv`` None) the signals are then ignored, so that one landing while the
    interpreter shuts down changes nothing; called with ``argv`` (a test, another program),
    the handlers it found are put back."""
    stopping.install()
    try:
        code = _main(argv)
    except BaseException as e:
        # A signal during start-up: nothing ran. An import it interrupts may raise something
        # else without saying why (numpy's C API import inside pydrake's): the signal did it.
        if stopping.from_stop(e) is None and not (stopping.requested() and isinstance(e, Exception)):
            raise
        code = 1
        if stopping.kept() is not None:
            what = f"({stopping.kept()})"
        elif not stopping.running():
            what = "during start-up (nothing ran; no log written)"
        else:
            what = f"(it interrupted {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
        print(f"uadt-drake: stopped by {stopping.name()} {what}", file=sys.stderr, flush=True)
    finally:
        stopping.finish(program=argv is None)
    note = stopping.later_note()
    if note:
        print(f"uadt-drake: {note}", file=sys.stderr, flush=True)
    return stopping.exit_code(code)


def _main(argv) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["surgeon-bridge"]:  # its own parser takes the rest
        from uadt_drake.apps.surgeon_bridge import main as surgeon_bridge_main

        return surgeon_bridge_main(argv[1:])
    args = make_parser().parse_args(argv)
    try:
        return importlib.import_module(f"uadt_drake.apps.{args.app}").main(args)
    except Exception as e:
        if not isinstance(e, _user_errors()):
            raise
        print(f"uadt-drake: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
