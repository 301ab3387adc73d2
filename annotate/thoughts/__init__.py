"""Templates -> thought strings (ClevrSkills / teleop thoughts, the LIBERO CoT)."""
