"""The calibration methods by name (a light module: the CLI's choices come from here)."""

__all__ = ["METHODS", "SERIAL_METHODS"]

#: The paper's InfoPSO and traditional PSO, Levenberg–Marquardt, and MAP with the
#: manufacturing-tolerance prior.
METHODS: tuple[str, ...] = ("infopso", "pso", "lm", "map")

#: The methods of the serial parts (probe manipulator, needle driver): least squares of the
#: identifiable parameters, and MAP with the tolerance priors (:mod:`.serial`).
SERIAL_METHODS: tuple[str, ...] = ("lm", "map")
