"""Simulators: scripted demo generation and simulator replay (ManiSkill3 / SAPIEN, LIBERO / MuJoCo)."""
