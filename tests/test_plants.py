import numpy as np
import pytest

from rcrid.errors import InputError
from rcrid.frf import freqresp
from rcrid.plants import mechanical_ss, three_mass


def test_three_mass_modes():
    P = three_mass()
    assert (P.ninputs, P.noutputs, P.nstates) == (1, 1, 6)
    fp = np.sort(np.abs(P.poles())) / (2 * np.pi)
    fz = np.sort(np.abs(P.zeros())) / (2 * np.pi)
    assert fp[:2] == pytest.approx([0, 0], abs=1e-5)  # rigid-body mode
    assert fp[2::2] == pytest.approx([12.0, 28.4], abs=0.05)
    assert fz[::2] == pytest.approx([8.5, 26.0], abs=0.05)
    # modal damping about 2.2 % and 4.0 %
    p = P.poles()
    p = p[np.abs(p) > 1]
    zeta = np.sort(-p.real / np.abs(p))[::2]
    assert zeta == pytest.approx([0.022, 0.040], abs=0.003)


def test_three_mass_peaks_on_fine_grid():
    # nearly undamped copy: the FRF peaks/notches sit at the stated undamped frequencies
    P = three_mass(d=(0.01, 0.01))
    f = np.linspace(5, 35, 30001)
    mag = np.abs(freqresp(P, f)[:, 0, 0] * (2 * np.pi * f) ** 2)
    inner = (mag[1:-1] > mag[:-2]) & (mag[1:-1] > mag[2:])
    lows = (mag[1:-1] < mag[:-2]) & (mag[1:-1] < mag[2:])
    assert f[1:-1][inner] == pytest.approx([12.0, 28.4], abs=0.1)
    assert f[1:-1][lows] == pytest.approx([8.5, 26.0], abs=0.1)


def test_mechanical_ss_rejects_bad_mass():
    with pytest.raises(InputError, match="positive definite"):
        mechanical_ss(np.diag([1.0, -1.0]), np.zeros((2, 2)), np.eye(2), [1, 0], [[1, 0]])
    with pytest.raises(InputError, match="symmetric"):
        mechanical_ss([[1.0, 0.1], [0.0, 1.0]], np.zeros((2, 2)), np.eye(2), [1, 0], [[1, 0]])


def test_three_mass_rejects_bad_parameters():
    with pytest.raises(InputError, match="positive"):
        three_mass(m=(1.0, 0.0, 1.0))
