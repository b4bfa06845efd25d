"""The spiral-inspect application shell: the command line that composes planner, service and storage."""
