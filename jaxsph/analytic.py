"""Analytic solutions used by the verification scenes (numpy; evaluated on the host).

* Taylor-Green vortex in the unit periodic box, U = 1, Re = U L / nu (b = -8 pi^2 / Re):
  u = -e^{bt} cos(2 pi x) sin(2 pi y), v = e^{bt} sin(2 pi x) cos(2 pi y),
  p = -rho e^{2bt} (cos 4 pi x + cos 4 pi y) / 4.
* Transient plane Poiseuille flow from rest between walls y = 0 and y = L driven by a body
  force F (Morris, Fox & Zhu 1997, Eq. 21):
  u(y, t) = F y (L - y) / (2 nu)
            - sum_n 4 F L^2 / (nu pi^3 (2n+1)^3) sin((2n+1) pi y / L) e^{-(2n+1)^2 pi^2 nu t / L^2}.
"""

from __future__ import annotations

import numpy as np


def taylor_green_decay(t: float, re: float) -> float:
    """Amplitude factor e^{bt}, b = -8 pi^2 / Re."""
    return float(np.exp(-8.0 * np.pi**2 * t / re))


def taylor_green_velocity(x: np.ndarray, t: float, re: float) -> np.ndarray:
    """Velocity [n, 2] at positions x [n, 2]."""
    a = taylor_green_decay(t, re)
    px, py = 2 * np.pi * x[:, 0], 2 * np.pi * x[:, 1]
    return a * np.stack([-np.cos(px) * np.sin(py), np.sin(px) * np.cos(py)], axis=1)


def taylor_green_pressure(x: np.ndarray, t: float, re: float, density: float = 1.0):
    """Pressure [n] at positions x [n, 2]."""
    a = taylor_green_decay(t, re)
    return -density * a**2 * (np.cos(4 * np.pi * x[:, 0]) + np.cos(4 * np.pi * x[:, 1])) / 4


def poiseuille_velocity(
    y: np.ndarray, t: float, *, viscosity: float, force: float, width: float, terms: int = 200
) -> np.ndarray:
    """Streamwise velocity u(y, t) of the start-up Poiseuille flow (Morris et al. 1997)."""
    y = np.asarray(y, dtype=np.float64)
    steady = force / (2 * viscosity) * y * (width - y)
    k = 2 * np.arange(terms)[:, None] + 1
    series = (
        4
        * force
        * width**2
        / (viscosity * np.pi**3 * k**3)
        * np.sin(k * np.pi * y[None, :] / width)
        * np.exp(-(k**2) * np.pi**2 * viscosity * t / width**2)
    )
    return steady - series.sum(axis=0)
