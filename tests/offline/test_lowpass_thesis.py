"""The input low-pass filter's continuous matrices against thesis eq. 5.48.

Eq. 5.48 prints a discrete realisation (A_f, B_f, C_f, D_f). Its transfer function is
reproduced by the Tustin (bilinear) discretisation at T_s = 1 ms of our continuous
2nd-order low-pass at 10 Hz with ζ = 1/√2 (Butterworth) — not with the ζ = 1 the text
states. rtlib keeps the text's ζ = 1 as the default (``options.zeta``) and this test
records both facts.
"""

import math

import numpy as np
from scipy import signal

from offline.models.augment import lowpass_matrices

THESIS_A = np.array([[1.9112, -0.9150], [1.0, 0.0]])
THESIS_B = np.array([[1.0], [0.0]])
THESIS_C = np.array([[0.0037, 0.0001]])
THESIS_D = np.array([[9.4469e-4]])


def _tf(a, b, c, d):
    num, den = signal.ss2tf(a, b, c, d)
    return num.ravel() / den[0], den / den[0]


def _discrete(zeta):
    a, b, c = lowpass_matrices(10.0, zeta)
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b[:, None], c[None, :], np.zeros((1, 1))), 1e-3, method="bilinear")
    return _tf(ad, bd, cd, dd)


def test_continuous_matrices_unit_dc_gain_and_cutoff():
    a, b, c = lowpass_matrices(10.0, 1.0)
    om = 2 * math.pi * 10
    assert np.allclose(a, [[0, 1], [-om**2, -2 * om]]) and np.allclose(b, [0, om**2]) and np.allclose(c, [1, 0])
    dc = c @ np.linalg.solve(-a, b)
    assert abs(dc - 1.0) < 1e-12
    # |G(jω)| at the natural frequency equals 1/(2ζ).
    g = c @ np.linalg.solve(1j * om * np.eye(2) - a, b)
    assert abs(abs(g) - 0.5) < 1e-12


def test_thesis_discrete_filter_is_butterworth_tustin_at_1ms():
    num_t, den_t = _tf(THESIS_A, THESIS_B, THESIS_C, THESIS_D)
    num_b, den_b = _discrete(1 / math.sqrt(2))
    assert np.allclose(den_b, den_t, atol=6e-4)  # printed to 4 decimals
    assert np.allclose(num_b, num_t, atol=2e-4)
    _, den_1 = _discrete(1.0)
    assert np.max(np.abs(den_1 - den_t)) > 1e-3  # ζ = 1 does not give eq. 5.48
