"""Experiment machinery: the paper's evaluation callback, the resumable sweep, the report and Q-maps."""
