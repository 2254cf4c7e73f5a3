"""Trained policies shipped with arise (policy.py files, one per body): `arise walk` renders them."""
