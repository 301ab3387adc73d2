"""ClevrSkills-style demos on ManiSkill3 / SAPIEN: scene, suction cup, oracle, recorder."""
