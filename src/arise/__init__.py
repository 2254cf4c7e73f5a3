"""arise: teach simulated bodies to walk with deep reinforcement learning."""

__version__ = "0.1.0"
