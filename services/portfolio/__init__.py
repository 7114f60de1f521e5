"""Portfolio operations: buildings, survey intake, history, schedules."""
