"""Experiment plans (plans/*.toml) and the resumable runner that turns them into committed result files."""
