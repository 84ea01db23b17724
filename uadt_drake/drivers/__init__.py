"""The device clients, read or commanded from the host: the Panda over LCM (panda_lcm.py),
the Omega.7 through the Force Dimension SDK (omega.py), the Arduino pedals over serial
(pedal_serial.py), haptic and pedal messages over LCM (lcm_haptic.py), the EPOS4 over CANopen
(epos4.py) and the surgeon side's haptic feedback link (haptic_link.py). What plays a device
when none is attached is in uadt_drake.standins."""
