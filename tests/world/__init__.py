"""Tests of the world package."""
