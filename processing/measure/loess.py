"""Linear LOESS of a leaf's depth with the span chosen by seed 000's eq. 20.

The fit is scikit-misc's ``loess`` (Cleveland's netlib dloess, BSD-3): degree 1, the span
``beta`` a share of the leaf's pixels. Eq. 20: residuals of the raw depth against the fit,
histogram bins of width ``b`` centred on 0; the 'rice terrace' (quantised stereo depth)
shows as a peak at 0 while the fit still follows the steps, so beta grows until
``min(h(0) - h(-b), h(0) - h(b)) / h(0) < T_h`` (b = 0.2 cm, T_h = 0.1 in the paper).

scikit-misc reads a C-ordered (n, 2) predictor as if it were column-major and silently
fits the wrong surface; :func:`_predictors` builds the layout it expects (a regression
test against a known plane and paraboloid guards it).
"""

from __future__ import annotations

import numpy as np

# Spans tried in turn (share of the leaf's pixels), the last one used when none meets eq. 20.
SPANS = (0.02, 0.03, 0.05, 0.08, 0.12, 0.18, 0.25, 0.35)
CELL = 0.5  # dloess interpolation cell (share of the span): 0.2 is its default, 0.5 is 2-3x faster
MIN_POINTS = 12  # a linear fit in 2-D needs a neighbourhood of at least this many pixels


def _predictors(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The (n, 2) array skmisc reads correctly: x then y, laid out as it expects."""
    return np.concatenate([np.asarray(x, float), np.asarray(y, float)]).reshape(-1, 2)


def loess_fit(x, y, z, span: float) -> np.ndarray:
    """Fitted values of a degree-1 LOESS of z over (x, y) at the data points."""
    from skmisc.loess import loess

    n = len(z)
    span = max(float(span), MIN_POINTS / max(n, 1))
    # The k-d tree's cells hold about n * span * cell points; dloess refuses too many cells
    # ("k-d tree limited by memory") on small leaves with small spans: coarser cells then.
    cell = CELL
    for _ in range(6):
        try:
            lo = loess(_predictors(x, y), np.asarray(z, float), span=min(span, 1.0), degree=1, cell=cell)
            lo.fit()
            return np.asarray(lo.outputs.fitted_values, float)
        except ValueError as exc:
            if "k-d tree" not in str(exc):
                raise
            cell *= 2
    lo = loess(_predictors(x, y), np.asarray(z, float), span=min(span, 1.0), degree=1, surface="direct")
    lo.fit()
    return np.asarray(lo.outputs.fitted_values, float)


def terrace_score(residual: np.ndarray, b: float) -> float:
    """Eq. 20's left side: min(h(0) - h(-b), h(0) - h(b)) / h(0), bins of width b centred on 0."""
    r = residual[np.isfinite(residual)]
    h0 = np.count_nonzero(np.abs(r) < b / 2)
    if h0 == 0:
        return 0.0
    hm = np.count_nonzero((r >= -1.5 * b) & (r < -b / 2))
    hp = np.count_nonzero((r > b / 2) & (r <= 1.5 * b))
    return min(h0 - hm, h0 - hp) / h0


def loess_eq20(x, y, z, *, b: float = 0.2, t_h: float = 0.1, spans=SPANS,
               span_min: float = 0.0) -> tuple[np.ndarray, float]:
    """(fitted z, span used): the smallest span of ``spans`` (>= span_min) meeting eq. 20."""
    z = np.asarray(z, float)
    tried = [s for s in spans if s >= span_min] or [spans[-1]]
    fit = None
    for s in tried:
        fit = loess_fit(x, y, z, s)
        if terrace_score(z - fit, b) < t_h:
            return fit, s
    return fit, tried[-1]
