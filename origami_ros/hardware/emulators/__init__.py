"""Device emulators on pseudo-terminals: a servo bus and a heater board, and the bench."""
