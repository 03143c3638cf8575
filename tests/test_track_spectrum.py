import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import trapezoid

from rail_env.track_spectrum import main, spectrum_fit
from rail_env.tracks import SPECTRA, ProfileTrack

# REFERENCE §3, written out here: FRA (Fryba's form, m³ per cycle/m) and ORE B176's
# German spectra (per rad/m, G(n) = 2 pi S(2 pi n)).
FRA_A = {1: 15.53e-8, 2: 8.85e-8, 3: 4.92e-8, 4: 2.75e-8, 5: 1.57e-8, 6: 0.98e-8}
GERMAN_AV = {"german-low": 4.032e-7, "german-high": 1.080e-6}


def reference_psd(spectrum, n):
    if spectrum.startswith("fra"):
        w1, w2 = 0.0233, 0.131
        return FRA_A[int(spectrum[3:])] * w2**2 * (n**2 + w1**2) / (n**4 * (n**2 + w2**2))
    omega, wc, wr = 2 * np.pi * n, 0.8246, 0.0206
    return 2 * np.pi * GERMAN_AV[spectrum] * wc**2 / ((omega**2 + wr**2) * (omega**2 + wc**2))


def cosines(spectrum, length, dx, seed, band=(2.0, 200.0)):
    """REFERENCE §3's synthesis, independent of rail_env.tracks: cosines of amplitude
    sqrt(2 G(n) dn) at uniform random phases, over ``band``'s wavelengths (m)."""
    rng = np.random.default_rng(seed)
    dn = 1.0 / length  # the record's own frequencies: every cosine whole over it
    n = np.arange(1 / band[1], 1 / band[0], dn)
    amplitude = np.sqrt(2 * reference_psd(spectrum, n) * dn)
    x = np.arange(0.0, length, dx)
    phases = rng.uniform(0, 2 * np.pi, n.size)
    z = np.zeros_like(x)
    for start in range(0, n.size, 256):  # in chunks: x.size x 256 at a time
        block = slice(start, start + 256)
        z += (amplitude[block] * np.cos(2 * np.pi * np.outer(x, n[block]) + phases[block])).sum(1)
    return x, z


@pytest.mark.parametrize("spectrum", SPECTRA)
def test_a_profile_of_each_spectrum_is_found_nearest_it_at_its_level(spectrum):
    x, z = cosines(spectrum, 3000.0, 0.25, seed=3)
    fit = spectrum_fit(x, z)
    assert fit.nearest.spectrum == spectrum, [(m.spectrum, m.distance) for m in fit.matches]
    assert fit.nearest.level_ratio == pytest.approx(1.0, abs=0.25)
    assert fit.nearest.spread < 0.2
    assert fit.wavelengths[0] == pytest.approx(3.0, rel=0.01) and fit.wavelengths[1] > 100
    # the RMS over the band compared, against the integral of the target PSD
    n = np.geomspace(1 / fit.wavelengths[1], 1 / fit.wavelengths[0], 20_000)
    rms = np.sqrt(trapezoid(reference_psd(spectrum, n), n))
    assert fit.rms_level == pytest.approx(rms, rel=0.15)
    # and in EN 13848-1's wavelength ranges D1 (3-25 m), D2 (25-70 m), D3 (70-150 m)
    assert set(fit.range_rms) == {"D1", "D2", "D3"}
    for name, (shorter, longer) in (("D1", (3, 25)), ("D2", (25, 70)), ("D3", (70, 150))):
        n = np.geomspace(1 / longer, 1 / shorter, 20_000)
        rms = np.sqrt(trapezoid(reference_psd(spectrum, n), n))
        assert fit.range_rms[name] == pytest.approx(rms, rel=0.2), name


def test_level_gradient_and_uneven_spacing():
    """The PSD scales with the square of the level; a gradient is removed; an uneven
    spacing is resampled at its median step."""
    x, z = cosines("fra5", 2000.0, 0.25, seed=1)
    base = spectrum_fit(x, z)
    doubled = spectrum_fit(x, 2 * z)
    twice = {m.spectrum: m for m in doubled.matches}
    for a in base.matches:
        b = twice[a.spectrum]
        assert b.level_ratio == pytest.approx(4 * a.level_ratio, rel=1e-9)
        assert b.spread == pytest.approx(a.spread, abs=1e-9)
    sloped = spectrum_fit(x, z + 0.004 * x)  # a 4 per mille gradient
    assert sloped.nearest.level_ratio == pytest.approx(base.nearest.level_ratio, rel=1e-6)
    keep = np.random.default_rng(0).random(x.size) > 0.1  # a tenth of the samples lost
    keep[[0, -1]] = True
    uneven = spectrum_fit(x[keep], z[keep])
    assert uneven.nearest.spectrum == "fra5"
    assert uneven.nearest.level_ratio == pytest.approx(base.nearest.level_ratio, rel=0.1)


def test_a_record_filtered_to_d1_compares_over_d1():
    """A recording car's output filtered to 3-25 m is like no spectrum over 3-150 m, and
    like its own over the band it holds."""
    x, z = cosines("fra4", 2000.0, 0.25, seed=5, band=(3.0, 25.0))
    assert spectrum_fit(x, z).nearest.distance > 0.5
    fit = spectrum_fit(x, z, wavelengths=(3.0, 25.0))
    assert fit.nearest.spectrum == "fra4" and fit.wavelengths == pytest.approx((3.0, 25.0))
    assert fit.nearest.level_ratio == pytest.approx(1.0, abs=0.25)
    for band in ((1.0, 25.0), (25.0, 3.0), (3.0, 300.0)):
        with pytest.raises(ValueError, match="wavelengths must lie within 3-150 m"):
            spectrum_fit(x, z, wavelengths=band)


def test_profiles_it_cannot_compare_are_refused():
    x = np.arange(0.0, 40.0, 0.25)
    with pytest.raises(ValueError, match=r"too few of the 3-150 m wavelengths"):
        spectrum_fit(x, np.sin(x))
    with pytest.raises(ValueError, match="PSD is zero"):
        spectrum_fit(np.arange(0.0, 2000.0, 0.25), np.zeros(8000))
    with pytest.raises(ValueError, match=r"the levels \(up to 1e\+200 m\) overflow the PSD"):
        spectrum_fit(np.arange(0.0, 2000.0, 0.25), 1e200 * np.sin(np.arange(8000.0)))
    with pytest.raises(ValueError, match="increase"):
        spectrum_fit([0.0, 1.0, 1.0, 2.0], [0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        spectrum_fit([0.0, 1.0, 2.0], [0.0, np.nan, 0.0])


def test_command_line_names_the_nearest_spectrum(tmp_path, capsys):
    x, z = cosines("german-high", 3000.0, 0.5, seed=2)
    path = tmp_path / "section.csv"
    # in millimetres, as a recording car's file may give them
    lines = [
        "distance (m),level (mm)",
        *(f"{a:.2f},{1000 * b:.4f}" for a, b in zip(x, z, strict=True)),
    ]
    path.write_text("\n".join(lines) + "\n")
    fit = main([str(path), "--plot", str(tmp_path / "psd.png")])
    out = capsys.readouterr().out
    assert fit.nearest.spectrum == "german-high"
    assert "nearest: german-high" in out and "train.py --spectrum german-high" in out
    assert (tmp_path / "psd.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    main([str(path), "--json"])
    record = json.loads(capsys.readouterr().out)
    assert record["nearest"] == "german-high" and len(record["matches"]) == len(SPECTRA)
    assert "note:" not in out  # 3 km: long enough
    shipped = Path(__file__).resolve().parent.parent / "examples" / "fra4_synthetic_section.csv"
    assert main([str(shipped)]).nearest.spectrum == "fra4"
    out = capsys.readouterr().out  # 600 m: too short for D3's 150-m waves
    assert "note: a section under 1000 m may be taken" in out
    assert re.search(r"D2 \(25-70 m\) [0-9.]+ mm, D3 \(70-150 m\) not resolved", out)
    x = np.arange(0.0, 2000.0, 0.25)
    ProfileTrack(x, 0.001 * np.sin(2 * np.pi * x / 20.0), speed=1.0).to_csv(tmp_path / "sine.csv")
    main([str(tmp_path / "sine.csv")])
    out = capsys.readouterr().out
    assert "note: the profile is like none of the spectra" in out and "train.py" not in out
    assert "--wavelengths 3 25 for D1" in out
    fit = main([str(path), "--wavelengths", "3", "25"])
    assert fit.wavelengths == pytest.approx((3.0, 25.0))
    assert "over 3-25 m" in capsys.readouterr().out
    ProfileTrack(np.arange(0.0, 30.0, 0.25), np.zeros(120), speed=1.0).to_csv(tmp_path / "s.csv")
    for argv, message in (
        ([str(tmp_path / "missing.csv")], "missing.csv"),
        ([str(tmp_path / "s.csv")], "a section of 64 m or more"),
        ([str(path), "--plot", str(tmp_path)], "is a folder"),
        ([str(path), "--wavelengths", "1", "25"], "wavelengths must lie within 3-150 m"),
        ([str(path), "--plot", str(path / "psd.png")], "cannot write"),  # in a file
    ):
        with pytest.raises(SystemExit) as stop:
            main(argv)
        assert stop.value.code == 2 and message in capsys.readouterr().err


def test_command_line_says_levels_in_mm_read_as_metres_once(tmp_path, capsys):
    """A profile in mm whose header names no unit reads 1000 times too rough: the
    command says so, once, as 'prog: warning: ...', and names the header that fixes it
    (it printed only a PSD 10^5 times FRA 1's)."""
    shipped = Path(__file__).resolve().parent.parent / "examples" / "fra4_synthetic_section.csv"
    track = ProfileTrack.from_csv(shipped, speed=1.0)
    in_mm = tmp_path / "in_mm.csv"
    ProfileTrack(track.distance, 1000 * track.levels, speed=1.0).to_csv(in_mm)
    main([str(in_mm)])
    err = capsys.readouterr().err
    assert err.count("python -m rail_env.track_spectrum: warning: track profile ") == 1, err
    assert "are the levels in mm" in err and "'level [mm]'" in err
    main([str(shipped)])
    assert "warning" not in capsys.readouterr().err
