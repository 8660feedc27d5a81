"""Runner: one headless run of a preset's protocol into a run file (checkpoints, resume, bed cache, provenance)."""
