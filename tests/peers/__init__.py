"""Peer programs the tests start as real processes (python -m tests.peers.NAME)."""
