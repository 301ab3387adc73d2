"""Teleoperated pick-and-place demonstrations (LeRobot v3.0 / v2.1 datasets or plain recordings)
labelled with the paper's gripper-keyframe heuristic ("Real-world experiments details")."""
