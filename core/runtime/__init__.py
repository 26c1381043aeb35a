"""The run loop and what it needs: scenarios, the simulated sensors, telemetry, the stack
builder and output files."""
