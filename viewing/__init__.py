"""Looking at runs: figures of a recorded run (``plots``). Reads records; never
starts a run and never imports the world or the agents.
"""
