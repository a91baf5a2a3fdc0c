"""The mock's defaults that the command lines name (no heavy imports: ``--help`` stays light)."""

DEFAULT_PROFILE = "px4-sih"  # mock, demo, sim and the tests fly PX4 SIH's vehicle by default
ESTIMATOR_CHOICES = ("auto", "profile", "truth", "gps", "vision")
DEFAULT_ESTIMATOR = "auto"  # vision where the profile's own estimate is EKF2 on GPS (profile.py)
