"""Tests of the viewing package."""
