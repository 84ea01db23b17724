"""``uadt-drake panda-sim-driver``: a simulated Panda answering on LCM as drake-franka-driver
does (uadt_drake.standins.panda_driver), as its own process."""

from __future__ import annotations

from uadt_drake.config import DEFAULT_HARDWARE_LCM_URL, load_scenario
from uadt_drake.standins.panda_driver import DriverOptions
from uadt_drake.standins.panda_driver import main as run_driver


def main(args) -> int:
    scenario = load_scenario(args.scenario)
    return run_driver(
        scenario, lcm_url=args.lcm_url or DEFAULT_HARDWARE_LCM_URL, command_channel=args.command_channel,
        status_channel=args.status_channel, duration=args.duration,
        options=DriverOptions(expire_sec=args.expire_sec, latch=args.latch, low_pass_freq=args.low_pass_freq,
                              lockstep_origin_us=args.lockstep_origin_us, control_mode=args.control_mode,
                              hand_channel=args.hand_channel),
        out=lambda line: print(line, flush=True))
