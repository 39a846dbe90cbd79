"""The launcher: validates a scenario, starts the world and the agents as processes, watches them, stops them, reports."""
