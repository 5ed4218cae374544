"""Co-simulation orchestration: system, master, recording, comparison and CLI."""
