"""What tissue does to an 18-G bevel needle in prostate: the ranges the twin draws from and the loop assumes.

The sources and how the ranges follow from them are in :mod:`trusbot.twin.tissue` (Webster
et al. 2006's bevel-tip model; Halstuch et al. 2018 and the 2016 bench study of 18-G
deflections; seed and marker displacements for the gland). They live here, below both the
twin and the closed loop, so that the loop's priors (:mod:`trusbot.tip_filter`) come from the
same published ranges as the twin's draws, never from a drawn tissue's values.
"""

__all__ = ["CURVATURE_RANGE_PER_MM", "GLAND_SHIFT_RANGE_MM", "GLAND_LENGTH_RANGE_MM"]

#: Curvature κ of an 18-G bevel needle in prostate-like tissue, 1/mm (radius 0.5–3 m; our estimate).
CURVATURE_RANGE_PER_MM = (1.0 / 3000.0, 1.0 / 500.0)
#: Displacement A of the gland along the needle, mm (our estimate).
GLAND_SHIFT_RANGE_MM = (0.5, 4.0)
#: In-tissue length λ over which the gland's displacement builds up, mm (our estimate).
GLAND_LENGTH_RANGE_MM = (15.0, 30.0)
