"""skyscout: GNSS-free indoor quadrotor autonomy (after "UAV Navigation in GNSS-denied Environments")."""

__version__ = "0.1.0"
