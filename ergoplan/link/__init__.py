"""Host side of the robot link: transports (`transport`), one robot (`client`), many (`fleet`), and the
virtual robot that serves the firmware's own link code over TCP (`virtual`).

The protocol itself (framing, message ids, versions) lives in `ergofw.protocol`, shared with the robot.
"""
