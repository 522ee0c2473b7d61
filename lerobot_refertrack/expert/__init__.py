"""The oracle expert: a privileged controller that follows the target from the simulator state (no pixels)."""
