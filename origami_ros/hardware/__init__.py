"""The physical arm: drivers (servo bus, heater board, tracker), state estimation, faults."""
