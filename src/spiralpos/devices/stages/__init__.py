"""Stage backends: NI-DAQmx step sequences, serial G-code (GRBL)."""
