"""Linear LOESS of a leaf's depth with the span chosen by seed 000's eq. 20.

The fit is scikit-misc's ``loess`` (Cleveland's netlib dloess, BSD-3): degree 1, the span
``beta`` a share of the leaf's pixels. Eq. 20: residuals of the raw depth against the fit,
histogram bins of width ``b`` centred on 0; the 'rice terrace' (quantised stereo depth)
shows as a peak at 0 while the fit still follows the steps, so beta grows until
``min(h(0) - h(-b), h(0) - h(b)) / h(0) < T_h`` (b = 0.2 cm, T_h = 0.1 in the paper).

The rule exists to remove terraces, and only runs where there are some: on depth without
plateaus (exact, sub-pixel, ToF-smooth) every residual of a small span sits inside the 0 bin,
the histogram cannot show a peak at resolution b and beta grew to the largest span, flattening
curved leaves (-2 to -3 % with exact depth, -15 to -20 % on the simulator's stereo depth). A leaf
is terraced when at least ``TERRACE_MIN`` of its 4-neighbour depth pairs are exactly equal (one
disparity level on both): about 0.9 with integer disparities, under 0.05 with exact depth, about
0.2 for the sub-pixel stereo here. Otherwise the smallest span is used. On simulated leaves with
integer-disparity terraces eq. 20 stops at beta 0.05-0.08 (area median -0.8 %, docs/processing.md).
The search fits a 1-in-4 subsample of a large leaf (the span is a share of the points, so the
neighbourhood keeps its size in pixels) and predicts the other pixels from the chosen fit.

scikit-misc reads a C-ordered (n, 2) predictor as if it were column-major and silently
fits the wrong surface; :func:`_predictors` builds the layout it expects (a regression
test against a known plane and paraboloid guards it).
"""

from __future__ import annotations

import numpy as np

# Spans tried in turn (share of the leaf's pixels), the last one used when none meets eq. 20.
SPANS = (0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.18)
TERRACE_MIN = 0.5  # share of exactly equal 4-neighbour depth pairs that makes a leaf terraced
SEARCH_POINTS = 3000  # above this many points the span search runs on a 1-in-4 grid subsample
CELL = 0.5  # dloess interpolation cell (share of the span): 0.2 is its default, 0.5 is 2-3x faster
MIN_POINTS = 12  # a linear fit in 2-D needs a neighbourhood of at least this many pixels


def _predictors(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The (n, 2) array skmisc reads correctly: x then y, laid out as it expects."""
    return np.concatenate([np.asarray(x, float), np.asarray(y, float)]).reshape(-1, 2)


def _model(x, y, z, span: float):
    """A fitted degree-1 skmisc loess of z over (x, y)."""
    from skmisc.loess import loess

    n = len(z)
    span = min(max(float(span), MIN_POINTS / max(n, 1)), 1.0)
    # The k-d tree's cells hold about n * span * cell points; dloess refuses too many cells
    # ("k-d tree limited by memory") on small leaves with small spans: coarser cells then.
    cell = CELL
    for _ in range(6):
        try:
            lo = loess(_predictors(x, y), np.asarray(z, float), span=span, degree=1, cell=cell)
            lo.fit()
            return lo
        except ValueError as exc:
            if "k-d tree" not in str(exc):
                raise
            cell *= 2
    lo = loess(_predictors(x, y), np.asarray(z, float), span=span, degree=1, surface="direct")
    lo.fit()
    return lo


def loess_fit(x, y, z, span: float) -> np.ndarray:
    """Fitted values of a degree-1 LOESS of z over (x, y) at the data points."""
    return np.asarray(_model(x, y, z, span).outputs.fitted_values, float)


def loess_predict(lo, x, y, box) -> np.ndarray:
    """The fitted surface at (x, y) (same layout rule as the fit); NaN outside ``box`` (x0, x1,
    y0, y1: the fitted points' bounds; dloess refuses to extrapolate)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    out = np.full(x.shape, np.nan)
    inside = (x >= box[0]) & (x <= box[1]) & (y >= box[2]) & (y <= box[3])
    if inside.any():
        out[inside] = np.asarray(lo.predict(_predictors(x[inside], y[inside])).values, float)
    return out


def terrace_score(residual: np.ndarray, b: float) -> float:
    """Eq. 20's left side: min(h(0) - h(-b), h(0) - h(b)) / h(0), bins of width b centred on 0."""
    r = residual[np.isfinite(residual)]
    h0 = np.count_nonzero(np.abs(r) < b / 2)
    if h0 == 0:
        return 0.0
    hm = np.count_nonzero((r >= -1.5 * b) & (r < -b / 2))
    hp = np.count_nonzero((r > b / 2) & (r <= 1.5 * b))
    return min(h0 - hm, h0 - hp) / h0


def terrace_share(x, y, z) -> float:
    """Share of 4-neighbour pixel pairs (integer x, y) whose depths are equal (to 1e-4)."""
    xi, yi = np.asarray(x, int), np.asarray(y, int)
    if xi.size < 2:
        return 0.0
    xi, yi = xi - xi.min(), yi - yi.min()
    g = np.full((yi.max() + 1, xi.max() + 1), np.nan)
    g[yi, xi] = z
    pairs = np.concatenate([(g[:, 1:] - g[:, :-1]).ravel(), (g[1:] - g[:-1]).ravel()])
    pairs = np.abs(pairs[np.isfinite(pairs)])
    return float(np.mean(pairs < 1e-4)) if pairs.size else 0.0


def loess_eq20(x, y, z, *, b: float = 0.2, t_h: float = 0.1, spans=SPANS,
               span_min: float = 0.0, at: tuple[np.ndarray, np.ndarray] | None = None,
               noise_cm: float = 0.0) -> tuple[np.ndarray, float]:
    """(fitted z, span used): the smallest span of ``spans`` (>= span_min) meeting eq. 20;
    the fitted surface at the points ``at`` (x, y) instead of the data points when given.

    ``noise_cm`` > 0: depth noise the chosen span's neighbourhoods average down to. A fit whose
    residuals scatter by sigma (1.4826 MAD) > noise_cm follows the noise (each local plane's
    slope, and with it the mesh area, is inflated): the span grows to at least
    span x (sigma / noise_cm)² (the neighbourhood's points grow as the noise's variance), up to
    the largest of ``spans``."""
    x, y, z = (np.asarray(a, float) for a in (x, y, z))
    tried = [s for s in spans if s >= span_min] or [spans[-1]]
    # Pixel coordinates: even x and even y keeps one pixel in four, evenly over the leaf.
    sub = ((x % 2 == 0) & (y % 2 == 0)) if z.size > SEARCH_POINTS else np.ones(z.size, bool)
    if sub.sum() < 4 * MIN_POINTS:
        sub = np.ones(z.size, bool)
    xs, ys, zs = x[sub], y[sub], z[sub]
    if terrace_share(x, y, z) < TERRACE_MIN:
        tried = tried[:1]  # no terraces to remove: the least smoothing
    chosen, lo = tried[-1], None
    for s in tried:
        lo = _model(xs, ys, zs, s)
        if terrace_score(zs - np.asarray(lo.outputs.fitted_values, float), b) < t_h:
            chosen = s
            break
    if noise_cm > 0 and lo is not None:
        res = zs - np.asarray(lo.outputs.fitted_values, float)
        sigma = 1.4826 * float(np.median(np.abs(res - np.median(res))))
        want = chosen * (sigma / noise_cm) ** 2
        if want > chosen:
            chosen = next((s for s in spans if s >= want), spans[-1])
            lo = _model(xs, ys, zs, chosen)
    if at is None and sub.all():
        return np.asarray(lo.outputs.fitted_values, float), chosen
    # Other pixels from the (subsample's) surface, its k-d tree interpolation: no refit.
    ex, ey = (x, y) if at is None else at
    return loess_predict(lo, ex, ey, (xs.min(), xs.max(), ys.min(), ys.max())), chosen
