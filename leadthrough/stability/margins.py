"""Stability margins of a discrete SISO loop ``L(z)`` (negative feedback ``1 + L = 0``).

The crossings are found on the exact frequency response of the state-space loop on a dense
logarithmic grid up to the Nyquist frequency and refined by Brent's method on
``L(exp(j w dt))``; every crossing is kept (``returnall``-style), so the low-frequency phase
crossing of a conditionally stable PID loop is seen as a gain-*reduction* margin. The disk
margin is the balanced (skew 0) SISO disk margin of :func:`control.disk_margins`, the closed-loop
poles are the eigenvalues of :func:`control.feedback` ``(L, 1)``; an unstable closed loop
reports disk margin 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control as ct
import numpy as np
import scipy.linalg
import scipy.optimize
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True)
class Margins:
    """Margins of one loop.

    gain_margin_db: smallest |gain margin| over all phase crossings [dB] (inf: none);
    gain_margins_db: all of them, signed (negative: gain *reduction* destabilises) [dB];
    phase_margin_deg: smallest phase margin over all gain crossings [deg] (inf: none);
    crossover: gain-crossover frequency of that phase margin [rad/s] (nan: none);
    delay_margin: smallest PM[rad] / w_c over the gain crossings [s] (inf: none);
    disk_margin: balanced disk margin alpha [-]; max_pole: largest closed-loop |pole| [-].
    """

    gain_margin_db: float
    phase_margin_deg: float
    crossover: float
    delay_margin: float
    disk_margin: float
    max_pole: float
    gain_margins_db: tuple[float, ...] = field(default=())
    phase_crossings: tuple[float, ...] = field(default=())

    @property
    def stable(self) -> bool:
        """All closed-loop poles strictly inside the unit circle."""
        return self.max_pole < 1.0 - 1e-9


def frequency_grid(dt: float, n: int = 1500, w_min: float = 1e-3) -> FloatArray:
    """Logarithmic grid from ``w_min`` [rad/s] to just below the Nyquist frequency ``pi/dt``, shape (n,)."""
    return np.geomspace(w_min, math.pi / dt * (1.0 - 1e-6), n)


def response(loop: ct.StateSpace, omega: FloatArray) -> ComplexArray:
    """``L(exp(j w dt)) = C (zI - A)^-1 B + D`` of a discrete SISO system at ``omega`` [rad/s], shape (len(omega),).

    One batched linear solve per call (no eigen-decomposition, so repeated poles at ``z = 1``
    are fine); the same numbers as ``loop.frequency_response(omega)``, several times faster.
    """
    a = np.asarray(loop.A, dtype=float)
    b = np.asarray(loop.B, dtype=float)[:, 0]
    c = np.asarray(loop.C, dtype=float)[0, :]
    d = float(np.asarray(loop.D)[0, 0])
    z = np.exp(1j * np.asarray(omega, dtype=float) * float(loop.dt))
    n = a.shape[0]
    if n == 0:
        return np.full(z.shape, d, dtype=np.complex128)
    mats = z[:, None, None] * np.eye(n)[None, :, :] - a[None, :, :]
    rhs = np.broadcast_to(b.astype(np.complex128), (z.size, n))[..., None]
    x = np.linalg.solve(mats, rhs)[..., 0]
    return np.asarray(x @ c + d, dtype=np.complex128)


def disk_margin(lw: ComplexArray) -> float:
    """Balanced (skew 0) SISO disk margin ``alpha = 1 / max_w |S - 1/2|``, ``S = 1 / (1 + L)``.

    ``lw``: loop response on a frequency grid, shape (n,). This is the SISO case of
    :func:`control.disk_margins` (the tests check that they agree); only meaningful for a
    stable closed loop.
    """
    s = 1.0 / (1.0 + lw)
    return float(1.0 / np.max(np.abs(s - 0.5)))


def _refine(f: object, lo: float, hi: float) -> float:
    func = f  # typing helper
    try:
        return float(scipy.optimize.brentq(func, lo, hi, xtol=1e-10 * max(hi, 1.0), rtol=1e-12))
    except ValueError:
        return 0.5 * (lo + hi)


def loop_margins(loop: ct.StateSpace, omega: FloatArray | None = None, neutral_modes: int = 0) -> Margins:
    """Gain, phase, delay and disk margins and closed-loop poles of the SISO discrete ``loop``.

    ``loop``: discrete :class:`control.StateSpace`, 1 input, 1 output, ``dt > 0`` [s].
    ``omega``: evaluation grid [rad/s] (default :func:`frequency_grid`).
    ``neutral_modes``: how many closed-loop eigenvalues exactly at ``z = 1`` (within 1e-7) are a
    known neutral mode that the loop output cannot see (the free position of the guided arm when
    the hand has no stiffness) and are left out of ``max_pole``.
    """
    dt = float(loop.dt)
    if not dt or dt <= 0:
        raise ValueError("loop must be a discrete system with dt > 0")
    w = frequency_grid(dt) if omega is None else omega
    lw = mimo_response(loop, w)[:, 0, 0]

    def at(x: float) -> complex:
        return complex(response(loop, np.array([x]))[0])

    # --- gain crossings |L| = 1 -> phase margins
    mag = np.abs(lw)
    pms: list[float] = []
    wcs: list[float] = []
    for i in np.nonzero(np.diff(np.sign(mag - 1.0)))[0]:
        wc = _refine(lambda x: abs(at(x)) - 1.0, float(w[i]), float(w[i + 1]))
        pm = math.degrees(math.remainder(np.angle(at(wc)) + math.pi, 2.0 * math.pi))
        pms.append(pm)
        wcs.append(wc)
    # --- phase crossings (L real and negative) -> gain margins
    gms: list[float] = []
    w180: list[float] = []
    im = lw.imag
    for i in np.nonzero(np.diff(np.sign(im)))[0]:
        if lw.real[i] >= 0 and lw.real[i + 1] >= 0:
            continue
        wx = _refine(lambda x: at(x).imag, float(w[i]), float(w[i + 1]))
        val = at(wx)
        if val.real < 0 and abs(val) > 0:
            gms.append(-20.0 * math.log10(abs(val)))
            w180.append(wx)
    # the Nyquist frequency itself: L is real there
    ln = at(math.pi / dt)
    if ln.real < 0 and abs(ln.imag) < 1e-9 * max(1.0, abs(ln)):
        gms.append(-20.0 * math.log10(abs(ln)))
        w180.append(math.pi / dt)
    if pms:
        k = int(np.argmin(pms))
        pm, wc = pms[k], wcs[k]
        dms = [math.radians(p) / x if p > 0 else 0.0 for p, x in zip(pms, wcs, strict=True)]
        dm = min(dms)
    else:
        pm, wc, dm = math.inf, math.nan, math.inf
    gm = min((abs(g) for g in gms), default=math.inf)
    closed = ct.feedback(loop, 1)
    poles = np.linalg.eigvals(np.asarray(closed.A)) if closed.nstates else np.zeros(0)
    for _ in range(neutral_modes):
        k = int(np.argmin(np.abs(poles - 1.0))) if poles.size else -1
        if k >= 0 and abs(poles[k] - 1.0) < 1e-7:
            poles = np.delete(poles, k)
    max_pole = float(np.max(np.abs(poles))) if poles.size else 0.0
    disk = disk_margin(lw) if max_pole < 1.0 else 0.0
    return Margins(gm, pm, wc, dm, disk, max_pole, tuple(gms), tuple(w180))


# ---------------------------------------------------------------------- MIMO loops from sampled responses


def mimo_response(sys: ct.StateSpace, omega: FloatArray) -> ComplexArray:
    """``G(exp(j w dt))`` of a discrete MIMO system at ``omega`` [rad/s], shape (len(omega), p, m).

    Complex Schur form ``A = U T U^H`` once, then ``(zI - T) y = U^H B`` by vectorised back-substitution:
    ``O(n^2)`` per frequency instead of a dense solve (the lifted hand loop has ~40 states).
    Repeated eigenvalues (delay chains, integrators) are fine.
    """
    a = np.asarray(sys.A, dtype=float)
    b = np.asarray(sys.B, dtype=float)
    c = np.asarray(sys.C, dtype=float)
    d = np.asarray(sys.D, dtype=float)
    z = np.exp(1j * np.asarray(omega, dtype=float) * float(sys.dt))
    n = a.shape[0]
    if n == 0:
        return np.broadcast_to(d.astype(np.complex128), (z.size, *d.shape)).copy()
    t, u = scipy.linalg.schur(a, output="complex")
    bt = u.conj().T @ b  # (n, m)
    m = b.shape[1]
    x = np.zeros((n, m, z.size), dtype=np.complex128)  # frequency last: contiguous rows
    for i in range(n - 1, -1, -1):
        acc = np.tensordot(t[i, i + 1 :], x[i + 1 :], axes=(0, 0)) if i + 1 < n else 0.0
        x[i] = (bt[i][:, None] + acc) / (z - t[i, i])[None, :]
    cu = c @ u
    out = np.tensordot(cu, x, axes=(1, 0))  # (p, m, w)
    return np.asarray(np.moveaxis(out, -1, 0) + d[None, :, :], dtype=np.complex128)


@dataclass(frozen=True)
class SampledMargins:
    """Margins read off a sampled SISO response: GM [dB], PM [deg], crossover [rad/s], delay margin [s], disk alpha."""

    gain_margin_db: float
    phase_margin_deg: float
    crossover: float
    delay_margin: float
    disk_margin: float


def sampled_margins(w: FloatArray, lw: ComplexArray, dt: float) -> SampledMargins:
    """Every gain and phase crossing of the sampled response ``lw`` at ``w`` [rad/s], interpolated.

    Crossings are located between grid points by linear interpolation in ``log w`` (of
    ``log|L|`` for gain crossings, of ``Im L / |L|`` for phase crossings); on the check's
    4000-point grid that is well below 0.1 deg / 0.1 dB. The Nyquist frequency ``pi/dt`` counts
    as a phase crossing when ``L`` is real negative there. Delay margin: smallest PM / w_c.
    """
    lw = np.asarray(lw)
    lg = np.log(w)
    mag = np.abs(lw)
    pms: list[float] = []
    wcs: list[float] = []
    lm = np.log(mag)
    for i in np.nonzero(np.diff(np.sign(lm)))[0]:
        s = lm[i] / (lm[i] - lm[i + 1])
        wc = float(np.exp(lg[i] + s * (lg[i + 1] - lg[i])))
        ph0 = np.angle(lw[i])
        dph = math.remainder(float(np.angle(lw[i + 1]) - ph0), 2 * math.pi)
        ph = ph0 + s * dph
        pms.append(math.degrees(math.remainder(ph + math.pi, 2 * math.pi)))
        wcs.append(wc)
    gms: list[float] = []
    im = lw.imag / np.maximum(mag, 1e-300)
    for i in np.nonzero(np.diff(np.sign(im)))[0]:
        if lw.real[i] >= 0 and lw.real[i + 1] >= 0:
            continue
        s = im[i] / (im[i] - im[i + 1])
        g = math.exp(lm[i] + s * (lm[i + 1] - lm[i]))
        gms.append(-20.0 * math.log10(g))
    if w[-1] >= math.pi / dt * (1 - 1e-5) and lw.real[-1] < 0 and abs(im[-1]) < 1e-3:
        gms.append(-20.0 * math.log10(mag[-1]))
    if pms:
        k = int(np.argmin(pms))
        pm, wc = pms[k], wcs[k]
        dm = min(math.radians(p) / x if p > 0 else 0.0 for p, x in zip(pms, wcs, strict=True))
    else:
        pm, wc, dm = math.inf, math.nan, math.inf
    gm = min((abs(g) for g in gms), default=math.inf)
    return SampledMargins(gm, pm, wc, dm, disk_margin(lw))


def tracked_eigenvalues(lw: ComplexArray) -> ComplexArray:
    """Eigenvalues of the 2 x 2 responses ``lw`` (n, 2, 2) as two continuous loci, shape (n, 2).

    ``lambda = tr/2 +- r``, ``r = sqrt(tr^2/4 - det)``; the square root's sign is chosen per
    frequency so that ``r`` moves continuously (a flip where the principal root jumps).
    """
    tr = lw[:, 0, 0] + lw[:, 1, 1]
    det = lw[:, 0, 0] * lw[:, 1, 1] - lw[:, 0, 1] * lw[:, 1, 0]
    r = np.sqrt(tr * tr / 4 - det)
    flip = np.abs(r[1:] - r[:-1]) > np.abs(r[1:] + r[:-1])
    sign = np.concatenate([[1.0], np.cumprod(np.where(flip, -1.0, 1.0))])
    r = r * sign
    return np.stack([tr / 2 + r, tr / 2 - r], axis=1)


def loop_at_a_time(lw: ComplexArray, angle: float) -> ComplexArray:
    """SISO loop of the 2 x 2 loop ``lw`` (n, 2, 2) broken in direction ``angle`` [rad], the orthogonal one closed.

    In the rotated frame ``R = [d, e]``: ``L_d = l_dd - l_de l_ed / (1 + l_ee)``.
    """
    c, s = math.cos(angle), math.sin(angle)
    r = np.array([[c, -s], [s, c]])
    lr = np.einsum("ji,wjk,kl->wil", r, lw, r)
    return np.asarray(lr[:, 0, 0] - lr[:, 0, 1] * lr[:, 1, 0] / (1.0 + lr[:, 1, 1]), dtype=np.complex128)
