"""Fitting flights to observed positions: synthetic oracle and the real juggling recording."""
import math

import pytest
import torch

import torchhoi
from torchhoi.qualisys import read_qualisys_tsv
from torchhoi.sim import fit_flights, flight_windows

D = torch.float64


def test_fit_recovers_known_states_and_gravity():
    g = torch.tensor([0.1, -9.7, 0.05], dtype=D)
    flights, truth = [], []
    for k in range(4):
        t = 1.0 + k + torch.arange(40, dtype=D) / 100
        x0 = torch.tensor([0.1 * k, 1.0, -0.2], dtype=D)
        v0 = torch.tensor([0.5, 3.0 - 0.3 * k, 0.1 * k], dtype=D)
        tau = (t - t[0])[:, None]
        flights.append((t, x0 + v0 * tau + 0.5 * g * tau ** 2))
        truth.append((x0, v0))
    fit = fit_flights(flights)
    torch.testing.assert_close(fit.gravity, g, atol=1e-9, rtol=0)
    torch.testing.assert_close(fit.positions, torch.stack([x for x, _ in truth]), atol=1e-9, rtol=0)
    torch.testing.assert_close(fit.velocities, torch.stack([v for _, v in truth]), atol=1e-9, rtol=0)
    assert fit.rms.max() < 1e-9
    fixed = fit_flights(flights, fit_gravity=False, gravity=(0.0, -9.81, 0.0))
    assert fixed.rms.max() > 1e-4  # the wrong gravity shows in the residual


def test_qualisys_reader_units_axes_and_gaps(tmp_path):
    text = ("NO_OF_FRAMES\t2\nNO_OF_MARKERS\t2\nFREQUENCY\t100\nMARKER_NAMES\ta\tb\n"
            "Frame\tTime\ta X\ta Y\ta Z\tb X\tb Y\tb Z\n"
            "1\t0.00\t1000.0\t2000.0\t3000.0\t0.000\t0.000\t0.000\n"
            "2\t0.01\t1.0\t2.0\t3.0\t4.0\t5.0\t6.0\n")
    p = tmp_path / "r.tsv"
    p.write_text(text)
    rec = read_qualisys_tsv(p)
    assert rec.names == ["a", "b"] and rec.frequency == 100.0
    torch.testing.assert_close(rec.positions[0, 0], torch.tensor([1.0, 3.0, -2.0], dtype=D))  # Z up -> Y up
    assert torch.isnan(rec.positions[0, 1]).all() and rec.valid().tolist() == [[True, False], [True, True]]
    p.write_text(text.replace("\t6.0\n", "\n"))
    with pytest.raises(ValueError, match=r"r\.tsv:7: expected 8 tab-separated values, found 7"):
        read_qualisys_tsv(p)
    p.write_text(text.replace("NO_OF_FRAMES\t2", "NO_OF_FRAMES\t3"))
    with pytest.raises(ValueError, match="header says 3 frames, found 2"):
        read_qualisys_tsv(p)


def test_fit_on_the_real_juggling_recording_recovers_gravity():
    rec = read_qualisys_tsv(torchhoi.data.path("jugglebot_5_ball_slice.tsv"))
    assert rec.positions.shape == (1500, 2, 3) and rec.frequency == 300.0
    flights = [(rec.times[w], rec.positions[w, m]) for m in range(2)
               for w in flight_windows(rec.positions[:, m, 1], rec.valid()[:, m])]
    assert len(flights) >= 8
    fit = fit_flights(flights)
    magnitude = fit.gravity.norm().item()
    assert abs(magnitude - 9.81) / 9.81 < 0.02
    tilt = math.degrees(math.acos(-fit.gravity[1].item() / magnitude))
    assert tilt < 5.0  # the recording's Z axis is (nearly) vertical
    assert fit.rms.max() < 0.008  # millimetre-level tracking noise, not a wrong model
