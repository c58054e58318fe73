"""The ground segment's tools: they read a run recording's telemetry (the bus frames and the FSW's
answers, as the ground would have received them), never its truth channels, and never import the
FSW or use an emulator (their modules load only with harness.recording's reader, whose records
carry the truth types). Truth is read only afterwards, to score what a tool estimated."""
