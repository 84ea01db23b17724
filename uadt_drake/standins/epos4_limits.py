"""What current limit the EPOS4 driver writes for a motor, and the torque at the forceps it allows.

``python3 -m uadt_drake.standins.epos4_limits`` brings the driver up against the simulated drive
for two commissioned motor data sets (and any given as ``KT_uNm_per_A:GEAR_NUM/GEAR_DEN``), then
closes the jaw on something held 0.08 rad short of its target so the current saturates, and
prints the current limit read back from 0x3001 sub 2, the output torque it allows and the
output torque measured while gripping (current x torque constant x gear).
"""

import sys
import time

import can

from uadt_drake.config import PAPER_TORQUE_LIMIT, Epos4Gripper
from uadt_drake.drivers.epos4 import Epos4Driver
from uadt_drake.standins.epos4 import MotorData, SimulatedEpos4

DEFAULT_MOTORS = ("30200:84/1", "13600:157/2")


def measure(motor: MotorData, channel: str, max_output_torque: float = PAPER_TORQUE_LIMIT) -> str:
    sim = SimulatedEpos4(can.Bus(interface="virtual", channel=channel, receive_own_messages=False), motor=motor)
    sim.start_thread()
    try:
        config = Epos4Gripper(interface="virtual", channel=channel, heartbeat_timeout=0.4,
                              host_heartbeat_period=0.05, host_heartbeat_timeout=0.5, connect_timeout=2.0)
        with Epos4Driver(config, max_output_torque=max_output_torque) as driver:
            deadline = time.monotonic() + 5.0
            while abs(driver.status().position - 0.1) > 1e-3 and time.monotonic() < deadline:
                driver.set_jaw(0.1)
                time.sleep(0.01)
            sim.place_obstacle(sim.raw_position - driver.data.to_counts(0.08))
            deadline = time.monotonic() + 5.0
            while not sim.statusword & (1 << 11) and time.monotonic() < deadline:
                driver.set_jaw(0.0)
                time.sleep(0.01)
            return (f"torque constant {motor.torque_constant} uN·m/A, gear {motor.gear_numerator}/"
                    f"{motor.gear_denominator}: 0x3001 sub 2 = {sim.value(0x3001, 2)} mA, "
                    f"{driver.data.output_torque(sim.value(0x3001, 2)):.4f} N·m allowed at the output; "
                    f"gripping: {abs(sim.current):.0f} mA, {sim.output_torque():.4f} N·m")
    finally:
        sim.close()


def main(argv=None):
    for k, spec in enumerate(argv or sys.argv[1:] or DEFAULT_MOTORS):
        kt, gear = spec.split(":")
        num, den = gear.split("/")
        print(measure(MotorData(torque_constant=int(kt), gear_numerator=int(num), gear_denominator=int(den)),
                      f"epos4-limits-{k}"))


if __name__ == "__main__":
    main()
