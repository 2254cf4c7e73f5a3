"""arise: teach simulated bodies to walk with deep reinforcement learning.

The command line is `arise` (cli.py); from Python, use `arise.api`.
"""

__version__ = "0.1.0"
