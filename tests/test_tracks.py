import itertools

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import quad

from rail_env.tracks import (
    SPECTRA,
    UNIFORM_PROFILE,
    BumpTrack,
    ProfilePool,
    ProfileTrack,
    RandomTrack,
    StepTrack,
    psd,
    random_profile,
    sample_tracks,
    sampling_code,
    wavelength_band,
)

# REFERENCE §3 (computed independently): RMS over the band, mm.
FRA_RMS_MM = {"fra1": 29.0, "fra2": 21.9, "fra3": 16.3, "fra4": 12.2, "fra5": 9.2, "fra6": 7.3}
GERMAN_RMS_MM = {"german-low": 2.9, "german-high": 4.7}


@pytest.mark.parametrize(("spectrum", "rms_mm"), [*FRA_RMS_MM.items(), *GERMAN_RMS_MM.items()])
def test_psd_band_rms_matches_reference(spectrum, rms_mm):
    lo, hi = (1.5, 305.0) if spectrum.startswith("fra") else (3.0, 150.0)
    var, _ = quad(lambda n: float(psd(spectrum, n)), 1 / hi, 1 / lo, limit=500)
    assert 1e3 * np.sqrt(var) == pytest.approx(rms_mm, abs=0.06)


def test_german_spectrum_converted_from_rad_per_m():
    n = 0.1
    omega = 2 * np.pi * n
    s = 1.080e-6 * 0.8246**2 / ((omega**2 + 0.0206**2) * (omega**2 + 0.8246**2))
    assert psd("german-high", n) == pytest.approx(2 * np.pi * s, rel=1e-12)


@pytest.mark.parametrize("spectrum", ["fra4", "german-high"])
def test_random_profile_welch_matches_psd(spectrum):
    lo, hi = (1.524, 304.8) if spectrum.startswith("fra") else (3.0, 150.0)
    dx = 0.1
    _x, z = random_profile(spectrum, 200_000.0, dx, np.random.default_rng(7))
    nperseg = int(2 * hi / dx) * 4
    n, g = signal.welch(z, fs=1 / dx, nperseg=nperseg, window="hann")
    # Interior of the band (avoid the edges where Welch's window smears the cut).
    sel = (n > 3 / hi) & (n < 0.7 / lo)
    ratio = g[sel] / psd(spectrum, n[sel])
    assert np.median(ratio) == pytest.approx(1.0, abs=0.05)
    # Averaged over octave-wide groups, each within 20 %.
    edges = np.geomspace(n[sel][0], n[sel][-1], 8)
    for a, b in itertools.pairwise(edges):
        group = (n[sel] >= a) & (n[sel] < b)
        assert np.mean(ratio[group]) == pytest.approx(1.0, rel=0.2)
    # and the variance matches the integral of the target over the band
    var, _ = quad(lambda k: float(psd(spectrum, k)), 1 / hi, 1 / lo, limit=500)
    assert np.var(z) == pytest.approx(var, rel=0.05)


def test_random_profile_seeded():
    a = random_profile("fra5", 500.0, 0.25, np.random.default_rng(3))[1]
    b = random_profile("fra5", 500.0, 0.25, np.random.default_rng(3))[1]
    c = random_profile("fra5", 500.0, 0.25, np.random.default_rng(4))[1]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("spectrum, length", [("fra4", 300.0), ("german-low", 120.0)])
def test_random_profile_is_its_sum_of_cosines(spectrum, length):
    """The docstring's definition summed directly, no FFT: one cosine per line n_k = k / L
    in the band, amplitude sqrt(2 G(n_k) / L), phase the k-th uniform draw."""
    dx = 0.25 if spectrum == "fra4" else 0.5
    x, z = random_profile(spectrum, length, dx, np.random.default_rng(11))
    total = len(x) * dx
    phases = np.random.default_rng(11).uniform(0.0, 2.0 * np.pi, len(x) // 2 + 1)
    lo, hi = wavelength_band(spectrum)
    k = np.arange(len(phases))
    band = (k / total >= 1 / hi) & (k / total <= 1 / lo)
    n_k, phi = k[band] / total, phases[band]
    amplitude = np.sqrt(2.0 * psd(spectrum, n_k) / total)
    direct = np.cos(2 * np.pi * np.outer(x, n_k) + phi) @ amplitude
    np.testing.assert_allclose(z, direct, rtol=0, atol=1e-12 * np.abs(direct).max())


def test_random_tracks_are_the_ones_the_results_were_measured_on():
    """Samples of three profiles as synthesised when the README's results were measured
    (held-out seed 1,002,000; 2026-12-23, before the synthesis was made faster). A change
    of the synthesis would change every random track, and every result, silently; rounding
    on another CPU stays far inside the tolerance."""
    pinned = {
        ("fra4", 300.0): ["-0x1.34a994153e998p-6", "0x1.baeff9eb89042p-6", "-0x1.34cc09fbde723p-6"],
        ("german-low", 300.0): [
            "0x1.53d86582eae42p-8",
            "-0x1.5a1c1205cd81fp-10",
            "0x1.52105e6e4a52bp-8",
        ],
        ("fra5", 381.3): ["0x1.18bc86a5917afp-7", "-0x1.5886e6a43ee87p-14", "0x1.182321ad875dfp-7"],
    }
    for (spectrum, length), values in pinned.items():
        dx = RandomTrack.default_dx(spectrum)
        z = random_profile(spectrum, length, dx, np.random.default_rng(1_002_000))[1]
        got = z[[0, len(z) // 2, -1]]
        np.testing.assert_allclose(got, [float.fromhex(v) for v in values], rtol=1e-9)


def test_random_track_resampled_at_speed():
    rng = np.random.default_rng(0)
    track = RandomTrack("german-low", speed=25.0, duration=4.0, rng=rng)
    t = np.linspace(0, 4.0, 333)
    np.testing.assert_allclose(
        track.level(t), np.interp(25.0 * t, track.distance, track.levels), atol=1e-15
    )
    assert track.level(np.array([0.0]))[0] == 0.0  # starts level
    assert track.distance[-1] >= 100.0


def test_random_track_ahead_continues_the_synthesised_process():
    """Past its synthesised length, a track with ``ahead`` goes on as the sum of cosines
    it was drawn as (REFERENCE §3: amplitude sqrt(2 G(n) dn), uniform phases), evaluated
    here directly; on that length it is the track without ``ahead``, to the bit."""
    speed, duration, ahead = 40.0, 4.0, 60.0  # 160 m synthesised, read to 220 m
    plain = RandomTrack("german-low", speed, duration, np.random.default_rng(8))
    track = RandomTrack("german-low", speed, duration, np.random.default_rng(8), ahead=ahead)
    dx = plain.distance[1]
    n_points = plain.distance.size
    assert n_points * dx == pytest.approx(speed * duration, abs=2 * dx)
    assert track.distance[-1] >= speed * duration + ahead
    np.testing.assert_array_equal(track.levels[:n_points], plain.levels)
    # the reference: its own draw of the phases, one per frequency line k / L
    total = n_points * dx
    lines = np.arange(n_points // 2 + 1) / total
    phases = np.random.default_rng(8).uniform(0.0, 2.0 * np.pi, lines.size)
    band = (lines >= 1 / 150.0) & (lines <= 1 / 3.0)
    amplitude = np.sqrt(2.0 * psd("german-low", lines[band]) / total)
    x = np.arange(0.0, speed * duration + ahead, dx)  # on the grid: no interpolation

    def cosines(at):
        return np.cos(2 * np.pi * np.outer(at, lines[band]) + phases[band]) @ amplitude

    want = cosines(x) - cosines(np.zeros(1))[0]
    np.testing.assert_allclose(track.level(x / speed), want, atol=1e-12)
    past = x > plain.distance[-1] + dx
    assert past.sum() > 200 and np.ptp(want[past]) > 1e-3  # compared a real stretch
    with pytest.raises(ValueError, match="ahead must be a finite distance"):
        RandomTrack("fra4", 30.0, 1.0, np.random.default_rng(0), ahead=-1.0)


def test_step_semantics():
    track = StepTrack(0.01, 0.5)
    np.testing.assert_array_equal(
        track.level(np.array([0.0, 0.4999, 0.5, 1.0])), [0, 0, 0.01, 0.01]
    )
    assert track.level(np.array([0.5]), left=True)[0] == 0.0
    assert track.breakpoints == (0.5,)
    assert StepTrack(1.0).level(np.array([0.0]))[0] == 1.0  # the paper's unit step at t = 0


def test_bump_shape_and_timing():
    track = BumpTrack(height=-0.02, length=4.0, speed=20.0, start=10.0)
    t_start, t_mid, t_end = 10.0 / 20.0, 12.0 / 20.0, 14.0 / 20.0
    lv = track.level(np.array([0.0, t_start, t_mid, t_end, 1.0]))
    np.testing.assert_allclose(lv, [0.0, 0.0, -0.02, 0.0, 0.0], atol=1e-15)
    # raised cosine: a quarter of the way along it is at half depth
    assert track.level(np.array([(10.0 + 1.0) / 20.0]))[0] == pytest.approx(-0.01)


def write(tmp_path, text):
    path = tmp_path / "profile.csv"
    path.write_text(text)
    return path


def test_profile_csv_round_trip(tmp_path):
    path = write(tmp_path, "distance,level\n0,0\n1,0.002\n3,-0.001\n")
    track = ProfileTrack.from_csv(path, speed=2.0)
    np.testing.assert_allclose(
        track.level(np.array([0.0, 0.25, 1.0, 2.0])), [0, 0.001, 0.0005, -0.001]
    )


def test_profile_csv_is_parsed_once_while_unchanged(tmp_path, monkeypatch):
    """One parse for the many envs of an evaluation; a changed file is read again."""
    import os

    from rail_env import tracks

    parsed = []
    parse = tracks._parse_profile
    monkeypatch.setattr(tracks, "_parse_profile", lambda path: parsed.append(path) or parse(path))
    tracks._read_profile.cache_clear()
    path = write(tmp_path, "distance,level\n0,0\n1,0.002\n")
    first = ProfileTrack.from_csv(path, speed=2.0)
    second = ProfileTrack.from_csv(path, speed=4.0)
    assert len(parsed) == 1 and second.duration == pytest.approx(0.25)
    np.testing.assert_array_equal(first.levels, second.levels)
    path.write_text("distance,level\n0,0\n1,0.005\n")
    os.utime(path, ns=(1, 1))  # a changed file, whatever the clock's resolution
    assert ProfileTrack.from_csv(path, speed=2.0).levels[-1] == 0.005 and len(parsed) == 2
    tracks._read_profile.cache_clear()


@pytest.mark.parametrize("start", [0.0, 37.3])
@pytest.mark.parametrize("uniform", [True, False])
def test_profile_runs_from_its_first_sample(uniform, start):
    """A measured section's chainage starts anywhere: the run starts at its first sample,
    or ``start`` m past it. A linear profile z = a + b x is interpolated exactly, so the
    level at t is a + b (x0 + start + v t) whatever the grid (the compiled refill
    included)."""
    x0, a, b, speed = 1234.5, 0.004, -2e-5, 25.0
    rng = np.random.default_rng(3)
    x = x0 + (np.arange(0, 400.0, 0.25) if uniform else np.r_[0, np.sort(rng.uniform(0, 400, 900))])
    x = np.unique(x)
    whole = ProfileTrack(x, a + b * x, speed)
    track = whole.starting_at(start)
    assert track.levels is whole.levels and whole.start == 0.0  # shared, not copied
    t = np.linspace(0.0, 0.99 * track.duration, 257)
    expected = a + b * (x0 + start + speed * t)
    np.testing.assert_allclose(track.level(t), expected, rtol=0, atol=1e-15)
    assert track.length == pytest.approx(x[-1] - x0)
    assert track.duration == pytest.approx((x[-1] - x0 - start) / speed)
    assert track.level(np.array([2 * track.duration]))[0] == pytest.approx(a + b * x[-1])
    kind, params, profile = sampling_code(track)
    assert (kind == UNIFORM_PROFILE) == uniform
    if uniform:
        out = np.zeros((1, 1, t.size))
        pool = ProfilePool(1)
        pool.set(0, profile)
        codes = (np.array([kind]), params[None], *pool.arrays())
        sample_tracks(out, np.array([0]), np.array([0.0]), t[None], *codes)
        np.testing.assert_allclose(out[0, 0], expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("start", [-1.0, 400.5, float("nan"), "10"])
def test_a_profile_start_off_the_profile_is_refused(start):
    track = ProfileTrack([100.0, 200.0, 500.0], [0.0, 0.001, 0.0], 30.0, name="line.csv")
    with pytest.raises(ValueError, match=r"start must be in \[0, 400\] m .*line.csv is 400 m long"):
        track.starting_at(start)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("distance,height\n0,0\n1,0\n", r"profile.csv:1: missing column\(s\) \['level'\]"),
        ("distance,level\n0,0\n1,abc\n", r"profile.csv:3: expected numbers"),
        ("distance,level\n0,0\n2,0\n1,0\n", r"profile.csv:4: distance 1.0 does not increase"),
        ("distance,level\n0,0\n1,nan\n", r"profile.csv:3: non-finite"),
        ("distance,level\n0,0\n1\n", r"profile.csv:3: expected numbers"),
        ("", r"profile.csv:1: empty file"),
        ("distance,level\n0,0\n", r"at least 2 data rows"),
        ("# survey 12\n\ndistance;level\n0;0\n", r"profile.csv: .*at least 2 data rows, got 1"),
        ("# survey 12\ndistance,level\n0,0\n# gap\n1,x\n", r"profile.csv:5: expected numbers"),
        ("# only a comment\n", r"profile.csv:1: empty file \(or only comments\)"),
        (
            "distance;level\n0;0\n1;1.234,5\n",  # a thousands separator: which locale?
            r"profile.csv:3: '1.234,5' has both a comma and a point; in a semicolon-separated",
        ),
        (  # a decimal comma in a comma-separated file: 0,0,5 would read as level 0
            "distance,level\n0,0\n0,25,0,5\n",
            r"profile.csv:3: \['0', '25', '0', '5'\] holds more numbers than the header names",
        ),
        (
            "distance,level;x\n0,0\n1,0\n",
            r"got \['distance', 'level;x'\]",
        ),
        ("# survey\ndistance\tlevel\n0\t0\n1\tx\n", r"profile.csv:4: expected numbers"),  # tabs
        (
            "0,0.001\n0.25,0.002\n",  # a logger's file without its header
            r"got \['0', '0.001'\] \(a line of numbers: the file has no header; add a first "
            r"line naming its columns\)",
        ),
        (
            "distance (m),level (in)\n0,0\n1,1\n",
            r"profile.csv:1: column 'level \(in\)' is in 'in'; the profile is read in metres, "
            r"from a column in m, mm, cm, km: convert it, or name it 'level' for m",
        ),
        ("Distance [mi],level\n0,0\n1,0\n", r"column 'Distance \[mi\]' is in 'mi'"),
        (  # a recording car's names: the hint names the renames that read them
            "Chainage (km),LL left [mm],Longitudinal level right [mm]\n0,0,0\n1,0,0\n",
            r"; to read 'Chainage \(km\)' as the distance, name it 'distance \(km\)'; to "
            r"read 'Longitudinal level right \[mm\]' as the level, name it 'level \[mm\]'$",
        ),
        ("distance,level (Mm)\n0,0\n1,0\n", r"column 'level \(Mm\)' is in 'Mm'"),  # not mm
        ("distance (km),level\n0,0\n1e306,0\n", r"distance 1e306 overflows a float once"),
        (  # a corrupt value: the ride ran on to 1e303 m/s², finite, and evaluate.py crashed
            "distance,level\n0,0\n0.25,1e300\n0.5,0\n",
            r"profile.csv: profile level 1e\+300 m at distance 0.25 m is beyond any track's "
            r"height \(10,000 m\)",
        ),
        (
            "distance,level (m),level (mm)\n0,0,0\n1,0,0\n",
            r"profile.csv:1: 2 columns are 'level' \(\['level \(m\)', 'level \(mm\)'\]\)",
        ),
    ],
)
def test_malformed_profile_names_file_and_line(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        ProfileTrack.from_csv(write(tmp_path, text), speed=10.0)


def test_a_mountain_line_s_levels_are_read_and_ride_as_at_sea_level(tmp_path):
    """Levels above sea level (3,000 m, as on the highest lines) are a track's: the env
    rides them as the same section at 0 m, to rounding, though a corrupt one of 1e300
    is refused (above)."""
    import gymnasium as gym

    import rail_env  # noqa: F401

    x = np.arange(0.0, 100.0, 0.25)
    z = 0.002 * np.sin(2 * np.pi * x / 7.0)
    rides = []
    for datum in (0.0, 3000.0):
        path = tmp_path / f"section-{datum:g}.csv"
        path.write_text(
            "distance,level\n" + "".join(f"{a},{datum + b}\n" for a, b in zip(x, z, strict=True))
        )
        env = gym.make("QuarterBogie-v0", track=str(path), speed=20.0, episode_seconds=0.5)
        env.reset(seed=0)
        rides.append([env.step(np.zeros(1, np.float32))[0] for _ in range(50)])
    np.testing.assert_allclose(rides[1], rides[0], rtol=0, atol=1e-5)


def test_a_profile_counted_down_is_run_in_its_order(tmp_path):
    """A chainage that decreases throughout (a recording car running towards lower
    chainage) is read, with a warning, as the profile written with the distance run from
    its first row: the same levels in the file's order. One that decreases, then not, is
    refused naming the data row."""
    from rail_env.user_warnings import RailEnvWarning

    down = write(tmp_path, "distance (km),level (mm)\n12.5,1\n12.49975,-2\n12.4995,3\n")
    run = tmp_path / "run.csv"
    run.write_text("distance,level\n0,0.001\n0.25,-0.002\n0.5,0.003\n")
    with pytest.warns(RailEnvWarning, match=r"decreases throughout \(12500 m down to 12499.5 m"):
        counted_down = ProfileTrack.from_csv(down, speed=20.0)
    expected = ProfileTrack.from_csv(run, speed=20.0)
    np.testing.assert_allclose(counted_down.distance, expected.distance, rtol=0, atol=1e-9)
    assert counted_down.levels.tolist() == expected.levels.tolist()
    t = np.linspace(0.0, 0.03, 7)
    np.testing.assert_allclose(counted_down.level(t), expected.level(t), rtol=0, atol=1e-15)
    back = write(tmp_path, "distance,level\n3,0\n2,0\n2.5,0\n1,0\n")
    with pytest.raises(ValueError, match=r"decreases from 3 m .* 2.5 m follows 2 m \(data row 3\)"):
        ProfileTrack.from_csv(back, speed=20.0)


def test_a_profile_in_millimetres_and_kilometres_is_read_in_metres(tmp_path):
    """A survey's usual units, named in the header: chainage in km, level in mm (any
    case); the arrays are those of the same profile written in metres."""
    plain = write(tmp_path, "distance,level\n1200.0,0.004\n1200.25,-0.0194\n1200.5,-0.018\n")
    surveyed = tmp_path / "survey.csv"
    survey = "Chainage,Distance [km],Level (MM)\nA,1.2,4\nB,1.20025,-19.4\nC,1.2005,-18\n"
    surveyed.write_text(survey)
    a, b = ProfileTrack.from_csv(plain, 30.0), ProfileTrack.from_csv(surveyed, 30.0)
    # The cells scaled as written, not as floats: -19.4 / 1000 and -18 x 0.001 in floats
    # miss -0.0194 and -0.018 by a bit; the survey's levels are the metres' to the bit.
    assert b.distance.tolist() == a.distance.tolist()
    assert b.levels.tolist() == a.levels.tolist()
    centimetres = write(tmp_path, "distance (cm),level (m)\n0,0\n25,0.001\n")
    assert ProfileTrack.from_csv(centimetres, 30.0).distance.tolist() == [0.0, 0.25]


def test_a_spreadsheets_profile_reads_as_the_plain_file(tmp_path):
    """A byte-order mark, CRLF line ends, comment lines, spaces and extra columns, as a
    survey exported from a spreadsheet may have, give the plain file's arrays."""
    plain = write(tmp_path, "distance,level\n0,0\n0.25,0.001\n0.5,-0.0005\n")
    expected = ProfileTrack.from_csv(plain, speed=10.0)
    exported = tmp_path / "exported.csv"
    exported.write_bytes(
        "\ufeff# line 3, up track, 2026-05-01\r\n"
        "chainage , Distance , Level , quality\r\n"
        "12000,0,0,ok\r\n"
        "# a gap in the survey's notes, not in the data\r\n"
        "12000.25 , 0.25 , 0.001 ,ok\r\n"
        "12000.5,0.5,-0.0005,ok\r\n\r\n".encode()
    )
    track = ProfileTrack.from_csv(exported, speed=10.0)
    assert track.distance.tolist() == expected.distance.tolist() == [0.0, 0.25, 0.5]
    assert track.levels.tolist() == expected.levels.tolist() == [0.0, 0.001, -0.0005]
    for name, text in (
        # tab-separated, as a logger or a spreadsheet's "Text (Tab delimited)" writes it
        (
            "exported.tsv",
            "# line 3\n\nchainage\tDistance\tLevel (mm)\n1\t0\t0\n2\t0.25\t1\n3\t0.5\t-0.5\n",
        ),
        # semicolons and decimal commas, as a spreadsheet in a German or French locale
        # saves "CSV"
        (
            "exported-de.csv",
            "# Strecke 3\nKm;Distance;Level (mm)\n12,0;0;0\n12,00025;0,25;1\n12,0005;0,5;-0,5\n",
        ),
    ):
        (tmp_path / name).write_text(text)
        track = ProfileTrack.from_csv(tmp_path / name, speed=10.0)
        assert track.distance.tolist() == expected.distance.tolist(), name
        assert track.levels.tolist() == expected.levels.tolist(), name


def test_a_profile_header_may_name_metres_and_must_be_utf8_or_marked_utf16(tmp_path):
    plain = ProfileTrack.from_csv(write(tmp_path, "distance,level\n0,0\n1,0.001\n"), 10.0)
    for header in ("distance (m),level (m)", "Distance [m], Level [ m ]"):
        track = ProfileTrack.from_csv(write(tmp_path, f"{header}\n0,0\n1,0.001\n"), 10.0)
        assert track.levels.tolist() == plain.levels.tolist()
    # a spreadsheet's "Unicode text" export: UTF-16 with its byte-order mark, tabs
    utf16 = tmp_path / "unicode.txt"
    utf16.write_bytes("distance\tlevel\r\n0\t0\r\n1\t0.001\r\n".encode("utf-16"))
    assert ProfileTrack.from_csv(utf16, 10.0).levels.tolist() == plain.levels.tolist()
    unmarked = tmp_path / "unmarked.csv"  # UTF-16 without its mark: refused, with a hint
    unmarked.write_bytes("distance,level\n0,0\n1,0.001\n".encode("utf-16-le"))
    with pytest.raises(ValueError, match=r"unmarked.csv: not UTF-8 text .*save it as CSV UTF-8"):
        ProfileTrack.from_csv(unmarked, 10.0)


def test_missing_profile_file(tmp_path):
    with pytest.raises(ValueError, match="cannot open profile file"):
        ProfileTrack.from_csv(tmp_path / "nope.csv", speed=10.0)


def test_bad_track_inputs():
    with pytest.raises(ValueError, match=r"unknown spectrum 'fra7'.*fra1"):
        psd("fra7", 0.1)
    assert len(SPECTRA) == 8
    with pytest.raises(ValueError, match="dx must be"):
        random_profile("fra4", 100.0, 1.0, np.random.default_rng())
    with pytest.raises(TypeError, match="Generator"):
        random_profile("fra4", 100.0, 0.1, 42)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="speed must be > 0"):
        BumpTrack(speed=-1.0)
    with pytest.raises(ValueError, match="step_time must be >= 0"):
        StepTrack(0.01, -1.0)
    with pytest.raises(ValueError, match="amplitude must be a finite"):
        StepTrack(float("nan"))


def test_compiled_sampling_of_many_tracks_equals_their_level():
    """The envs' refill (one compiled call for steps, bumps, uniform profiles) against
    each track's own ``level``; a non-uniform profile is left to its ``level``."""
    from rail_env.tracks import GENERIC, sample_tracks, sampling_code

    rng = np.random.default_rng(3)
    tracks = [
        StepTrack(0.01, 0.02),  # sampled exactly at the step too
        StepTrack(-0.03, 0.5),
        BumpTrack(0.02, 3.0, 25.0, 1.0),
        RandomTrack("fra4", 30.0, 2.0, rng),
        ProfileTrack([0.0, 1.0, 2.0, 10.0], [0.0, 0.01, -0.01, 0.02], 20.0),  # not uniform
    ]
    codes = [sampling_code(t) for t in tracks]
    assert [c[0] for c in codes][-1] == GENERIC
    offsets = np.arange(6)[:, None] * 0.01 + np.linspace(0, 0.01, 11)[None, :]
    t0 = np.array([0.0, 0.45, 0.02, 0.37, 0.1])
    out = np.full((6, len(tracks), 11), np.nan)
    rows = np.arange(len(tracks))
    kinds = np.array([c[0] for c in codes])
    params = np.array([c[1] for c in codes])
    pool = ProfilePool(len(tracks))
    for i, (_, _, profile) in enumerate(codes):
        pool.set(i, profile)
    sample_tracks(out, rows, t0, offsets, kinds, params, *pool.arrays())
    for i, track in enumerate(tracks[:-1]):
        np.testing.assert_allclose(out[:, i], track.level(t0[i] + offsets), rtol=0, atol=1e-15)
    assert np.isnan(out[:, -1]).all()
    assert out[1, 0, 9] == 0.0 and out[2, 0, 0] == 0.01  # t = 0.019 before, 0.02 on the step


def test_profile_pool_holds_each_profile_whatever_the_order_of_changes():
    """Each slot's segment equals the array it was last given, through in-place copies,
    new layouts, profiles several slots share, and slots emptied; private segments do
    not overlap."""
    rng = np.random.default_rng(7)
    n = 6
    pool = ProfilePool(n)
    measured = rng.normal(size=50)  # one array several slots hold, as a measured track
    held: list = [None] * n
    layouts = 0
    for step in range(300):
        i = int(rng.integers(n))
        levels = [None, measured, rng.normal(size=rng.integers(2, 40))][min(rng.integers(4), 2)]
        pool.set(i, levels)
        held[i] = levels
        if step % 7 == 0:
            before = pool.data
            data, start, size = pool.arrays()
            layouts += data is not before
            private = []
            for j, lv in enumerate(held):
                if lv is None:
                    assert size[j] == 0
                    continue
                np.testing.assert_array_equal(data[start[j] : start[j] + size[j]], lv)
                if lv is not measured:
                    private.append((start[j], start[j] + size[j]))
            private.sort()
            assert all(a[1] <= b[0] for a, b in itertools.pairwise(private))
    assert 0 < layouts < 300 // 7  # some changes were copied in place, some laid out anew
    for j in range(3):
        pool.set(j, measured)
    start = pool.arrays()[1]
    assert len({int(start[j]) for j in range(3)}) == 1  # stored once


def test_profile_to_csv_reads_back_the_same_arrays(tmp_path):
    """Every digit written: a random profile, and an uneven grid, read back bit for bit."""
    random = RandomTrack("fra4", speed=30.0, duration=2.0, rng=np.random.default_rng(3))
    uneven = ProfileTrack([-3.5, 0.1, 0.30000000000000004, 7.0], [1e-3, -2e-17, 0.0, 4.2], 10.0)
    for track in (random, uneven):
        back = ProfileTrack.from_csv(track.to_csv(tmp_path / "p.csv"), track.speed)
        np.testing.assert_array_equal(back.distance, track.distance)
        np.testing.assert_array_equal(back.levels, track.levels)
    assert [p.name for p in tmp_path.iterdir()] == ["p.csv"]  # no temporary file left


def test_the_shipped_example_section_is_its_scripts_output_and_fra4(tmp_path):
    import sys
    from pathlib import Path

    from scipy.integrate import quad

    examples = Path(__file__).resolve().parent.parent / "examples"
    sys.path.insert(0, str(examples))
    import make_fra4_synthetic_section as script

    shipped = examples / "fra4_synthetic_section.csv"
    assert script.main(["--out", str(tmp_path / "again.csv")]).read_bytes() == shipped.read_bytes()
    track = ProfileTrack.from_csv(shipped, speed=30.0)
    assert track.distance[0] == 12_000.0 and track.length == pytest.approx(600.0 - 0.25)
    np.testing.assert_allclose(np.diff(track.distance), 0.25)
    # The synthesis is periodic over the section, so the variance of the waves 1.524-30 m
    # long (tens of periods in 600 m) is the PSD's integral over that band.
    z = track.levels - track.levels.mean()
    n, spectrum = np.fft.rfftfreq(z.size, 0.25), np.fft.rfft(z)
    band = (n >= 1 / 30) & (n <= 1 / 1.524)
    variance = 2 * np.sum(np.abs(spectrum[band]) ** 2) / z.size**2
    target, _ = quad(lambda k: float(psd("fra4", k)), 1 / 30, 1 / 1.524, limit=500)
    assert variance == pytest.approx(target, rel=0.1)  # fra3: 1.8x, fra5: 0.57x


def test_a_profile_rewritten_within_the_clocks_tick_is_read_again(tmp_path):
    """Two same-size files written by to_csv in one tick of a coarse file clock: the
    rename gives the new one another inode, so the parse cache does not serve the old."""
    import os

    path = tmp_path / "p.csv"
    ProfileTrack([0.0, 1.0], [0.001, 0.002], 1.0).to_csv(path)
    first = path.stat()
    assert ProfileTrack.from_csv(path, 1.0).levels.tolist() == [0.001, 0.002]
    ProfileTrack([0.0, 1.0], [0.002, 0.001], 1.0).to_csv(path)
    os.utime(path, ns=(first.st_atime_ns, first.st_mtime_ns))  # the same tick
    assert path.stat().st_size == first.st_size
    assert ProfileTrack.from_csv(path, 1.0).levels.tolist() == [0.002, 0.001]


@pytest.mark.parametrize("ahead", [0.0, 40.0])
def test_a_random_track_is_the_checked_profile_of_its_synthesis(ahead):
    """RandomTrack sets its grid itself, without ProfileTrack's checks of a file's
    samples: it must be the profile those checks would have built, bit for bit."""
    track = RandomTrack("fra4", 30.0, 2.0, np.random.default_rng(5), ahead=ahead)
    x, z = random_profile("fra4", 60.0, RandomTrack.default_dx("fra4"), np.random.default_rng(5))
    if ahead:  # periodic: the synthesis repeated out to the preview's reach
        n = len(track.distance)
        z = z[np.arange(n) % z.size]
        x = np.arange(n, dtype=np.float64) * (x[1] - x[0])
    checked = ProfileTrack(x, z - z[0], 30.0, name="fra4")
    np.testing.assert_array_equal(track.distance, checked.distance)
    np.testing.assert_array_equal(track.levels, checked.levels)
    assert (track._uniform, track.speed, track.name) == (checked._uniform, 30.0, "fra4")
    t = np.linspace(0.0, 2.5, 301)
    np.testing.assert_array_equal(track.level(t), checked.level(t))


def test_the_command_line_writes_a_random_profile_that_reads_back_as_synthesised(tmp_path, capsys):
    """python -m rail_env.tracks: the file holds random_profile's arrays to the bit, its
    RMS is REFERENCE §3's (16.3 mm for FRA 3 over 1.5-305 m) and its spectrum is found
    nearest the one asked."""
    from rail_env import tracks
    from rail_env.track_spectrum import spectrum_fit

    out = tmp_path / "fra3.csv"
    assert tracks.main(["fra3", "--out", str(out), "--length", "3000", "--seed", "4"]) == out
    said = capsys.readouterr().out
    assert said.startswith(f"wrote {out}: 3000 m of fra3 every 0.25 m (seed 4")
    x, z = random_profile("fra3", 3000.0, 0.25, np.random.default_rng(4))
    track = ProfileTrack.from_csv(out, speed=30.0)
    assert track.distance.tolist() == x.tolist() and track.levels.tolist() == z.tolist()
    assert np.sqrt(np.mean(z**2)) == pytest.approx(0.0163, rel=0.15)
    assert spectrum_fit(track.distance, track.levels).nearest.spectrum == "fra3"
    for argv, message in (
        (["fra3", "--out", str(out), "--spacing", "1"], "--spacing must be in (0, 0.381] m"),
        (["fra3", "--out", str(out), "--length", "100"], "at least the spectrum's longest"),
        (["german-low", "--out", str(tmp_path)], "is a folder"),
        (["fra7", "--out", str(out)], "invalid choice: 'fra7'"),
    ):
        with pytest.raises(SystemExit) as stop:
            tracks.main(argv)
        assert stop.value.code == 2 and message in capsys.readouterr().err
