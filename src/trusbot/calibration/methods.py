"""The calibration methods by name (a light module: the CLI's choices come from here)."""

__all__ = ["METHODS"]

#: The paper's InfoPSO and traditional PSO, Levenberg–Marquardt, and MAP with the
#: manufacturing-tolerance prior.
METHODS: tuple[str, ...] = ("infopso", "pso", "lm", "map")
