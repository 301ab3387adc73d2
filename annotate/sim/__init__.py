"""Simulators the toolkit drives itself: demo generation (ManiSkill3 / SAPIEN, LIBERO / MuJoCo) and replay."""
