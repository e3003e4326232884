"""Generate ``your_stage_frf.csv``: the example FRF of docs/your-system.md.

"Your" stage: a 2.0 kg carriage driven by a voice coil through its amplifier (4 N/V, so the
FRF input is the amplifier command in V), measured by an encoder on the carriage (m). The
carriage carries a 0.4 kg sensor head on a flexure (first resonance near 120 Hz) and its
guide has a 0.8 kg frame mode (near 410 Hz). 500 log-spaced lines 0.5..3000 Hz, with 0.3 %
complex Gaussian measurement noise (seed 7), as a measured FRF would have.

Run from the repository root: ``python examples/make_your_stage_frf.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rcrid.frf import FRF, freqresp, save_frf
from rcrid.plants import mechanical_ss


def your_stage():
    """The state-space model the example FRF is computed from (V -> m)."""
    m = np.array([2.0, 0.4, 0.8])
    k1, k2 = 0.4 * (2 * np.pi * 110.0) ** 2, 0.8 * (2 * np.pi * 400.0) ** 2
    d1, d2 = 4.0, 12.0
    K = np.array([[k1 + k2, -k1, -k2], [-k1, k1, 0.0], [-k2, 0.0, k2]])
    D = np.array([[d1 + d2, -d1, -d2], [-d1, d1, 0.0], [-d2, 0.0, d2]])
    return mechanical_ss(np.diag(m), D, K, [[4.0], [0.0], [0.0]], [[1.0, 0.0, 0.0]],
                         input_names=["u_amp"], output_names=["x_enc"])


def main(out: Path | None = None) -> Path:
    out = Path(__file__).with_name("your_stage_frf.csv") if out is None else out
    f = np.geomspace(0.5, 3000.0, 500)
    H = freqresp(your_stage(), f)
    rng = np.random.default_rng(7)
    H = H * (1 + 0.003 * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)))
    frf = FRF(f, H, input_units=("V",), output_units=("m",), input_names=("u_amp",),
              output_names=("x_enc",))
    return save_frf(frf, out)


if __name__ == "__main__":
    print(main())
