"""Files: ParaView output, checkpoints, saved states and scene files."""
