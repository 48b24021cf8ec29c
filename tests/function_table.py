"""Elementary functions with their numpy twins, sample ranges and box widths: what the enclosure
tests of every number type (Interval, Affine, Taylor2) run over."""

import numpy as np

from rsca_gym import interval as iv

FUNCS = {
    "sin": (iv.sin, np.sin, (-20, 20), 8.0),
    "cos": (iv.cos, np.cos, (-20, 20), 8.0),
    "arctan": (iv.arctan, np.arctan, (-5, 5), 4.0),
    "sqrt": (iv.sqrt, np.sqrt, (0.01, 9), 3.0),
    "reciprocal": (lambda x: 1.0 / x, lambda x: 1.0 / x, (0.2, 5), 2.0),
    "square": (lambda x: x.square() if isinstance(x, iv.Interval) else x * x, np.square, (-3, 3), 3.0),
    "poly": (lambda x: x * x * x - 2.0 * x + 0.5, lambda x: x**3 - 2 * x + 0.5, (-2, 2), 2.0),
    "composite": (
        lambda x: iv.sin(iv.arctan(x) * 3.0) / (x * x + 1.0),
        lambda x: np.sin(np.arctan(x) * 3) / (x * x + 1),
        (-4, 4),
        3.0,
    ),
}
