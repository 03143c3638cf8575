import math

import numpy as np
import pytest

from rail_env.comfort import (
    ACCURACY_BAND,
    WEIGHTINGS,
    WeightingFilter,
    _discrete_sos,
    crest_factor,
    mean_comfort_vertical,
    mtvv,
    ride_comfort,
    running_rms,
    sperling_weighting,
    sperling_wz,
    streaming_gain_error,
    vdv,
    weighted_rms,
    weighting_response,
)
from rail_env.integrator import RK4Integrator
from rail_env.system import SuspensionSystem

# ISO 2631-1 Table 3, Wk x 1000 (REFERENCE §2).
WK_TABLE = {
    0.5: 418,
    1.0: 482,
    2.0: 531,
    4.0: 967,
    5.0: 1039,
    6.3: 1054,
    8.0: 1036,
    10.0: 988,
    16.0: 768,
    31.5: 405,
    80.0: 132,
}


def wb_formula(f):
    """EN 12299 Wb, written out from its definition (REFERENCE §2)."""
    s = 2j * np.pi * np.asarray(f, float)
    w = lambda fr: 2 * np.pi * fr  # noqa: E731
    q1, q2, q3, q4, k = 1 / np.sqrt(2), 0.63, 0.8, 0.8, 0.4
    hp = s**2 / (s**2 + w(0.4) / q1 * s + w(0.4) ** 2)
    lp = 1 / (1 + s / (q1 * w(100)) + s**2 / w(100) ** 2)
    tr = (w(16) ** 2 / w(16) * s + w(16) ** 2) / (s**2 + w(16) / q2 * s + w(16) ** 2)
    st = k * (s**2 / w(2.5) ** 2 + s / (q3 * w(2.5)) + 1) / (s**2 / w(4) ** 2 + s / (q4 * w(4)) + 1)
    return np.abs(hp * lp * tr * st)


def test_analog_wk_reproduces_iso_table():
    for f, factor in WK_TABLE.items():
        # the table is printed to three figures
        assert abs(weighting_response(f, "Wk")) * 1000 == pytest.approx(factor, rel=0.004)


def test_analog_wb_matches_definition():
    f = np.geomspace(0.1, 100, 50)
    np.testing.assert_allclose(np.abs(weighting_response(f, "Wb")), wb_formula(f), rtol=1e-10)


def env_sampling_rates():
    """The streaming filter runs at the integrator's sub-step rate for the env's periods."""
    system = SuspensionSystem()
    return sorted({1.0 / RK4Integrator(system, dt=dt).h for dt in (0.002, 0.005, 0.01)})


def steady_gain(filt, f):
    """Exact steady-state gain of the filter's own recursion: |C (zI - A)^-1 B + D|."""
    a, b, c, d = filt.state_space()
    z = np.exp(2j * np.pi * f / filt.fs)
    return abs(c @ np.linalg.solve(z * np.eye(len(b)) - a, b) + d)


def test_streaming_recursion_has_that_gain():
    filt = WeightingFilter("Wk", 1000.0)
    f = 5.0
    t = np.arange(0, 25.0, 1 / filt.fs)  # 20 s settles the 0.4 Hz high-pass
    y = filt.filter(np.sin(2 * np.pi * f * t))
    tail = y[t > 24.0]
    assert np.sqrt(2 * np.mean(tail**2)) == pytest.approx(steady_gain(filt, f), rel=1e-3)
    assert steady_gain(filt, f) == pytest.approx(WK_TABLE[5.0] / 1000, rel=0.01)


@pytest.mark.parametrize("fs", env_sampling_rates())
def test_streaming_wk_reproduces_table_at_env_rates(fs):
    for f, factor in WK_TABLE.items():
        if f > 31.5:
            continue
        gain = steady_gain(WeightingFilter("Wk", fs), f)
        assert gain == pytest.approx(factor / 1000, rel=0.01), f


@pytest.mark.parametrize("fs", env_sampling_rates())
def test_streaming_wb_matches_definition_at_env_rates(fs):
    for f in (0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 31.5):
        gain = steady_gain(WeightingFilter("Wb", fs), f)
        assert gain == pytest.approx(wb_formula(f), rel=0.01), f


def test_analog_sperling_is_its_b_function():
    f = np.geomspace(0.05, 200.0, 300)
    np.testing.assert_allclose(np.abs(weighting_response(f, "Sperling")), sperling_b(f), rtol=1e-12)
    np.testing.assert_allclose(sperling_weighting(f), sperling_b(f), rtol=1e-12)  # Wz's


@pytest.mark.parametrize("fs", env_sampling_rates())
def test_streaming_sperling_matches_b_at_env_rates(fs):
    filt = WeightingFilter("Sperling", fs)
    assert filt.n_states == 3  # a first-order section and a second-order one, no idle state
    assert np.abs(np.linalg.eigvals(filt.a)).max() < 1.0
    for f in (0.1, 0.5, 1.0, 2.0, 4.0, 6.0, 8.0, 16.0, 30.0):
        assert steady_gain(filt, f) == pytest.approx(sperling_b(f), rel=0.01), f


def test_streaming_sperling_recursion_has_that_gain():
    filt = WeightingFilter("Sperling", 1000.0)
    t = np.arange(0, 12.0, 1 / filt.fs)  # the 0.72 Hz high-pass settles within seconds
    for f in (1.0, 6.0):
        y = filt.filter(np.sin(2 * np.pi * f * t))
        assert np.sqrt(2 * np.mean(y[t > 10.0] ** 2)) == pytest.approx(sperling_b(f), rel=2e-3)
        filt.reset()


def test_wz_is_the_b_weighted_rms_to_the_power_2_over_6_67(rng):
    """For a record within Sperling's 0.5-30 Hz band, Wz from its spectrum (sperling_wz)
    equals ``(100 a_B)^(2/6.67)`` of the RMS ``a_B`` of the B-weighted record."""
    fs, n = 200.0, 120_000
    spectrum = np.fft.rfft(rng.normal(size=n))
    f = np.fft.rfftfreq(n, 1 / fs)
    spectrum[(f < 0.6) | (f > 29.0)] = 0.0
    a = 0.1 * np.fft.irfft(spectrum, n)
    a_b = weighted_rms(a, fs, "Sperling")
    assert sperling_wz(a, fs) == pytest.approx((100 * a_b) ** (2 / 6.67), rel=2e-3)


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_streaming_gain_error_matches_scipy_sosfreqz(weighting):
    from scipy.signal import sosfreqz

    for fs in (200.0, 1000.0, 4000.0):
        sos = _discrete_sos(weighting, fs)
        f = np.geomspace(*ACCURACY_BAND, 200)
        f = f[f < 0.45 * fs]
        h = sosfreqz(sos, worN=f, fs=fs)[1]
        expected = np.max(np.abs(np.abs(h) / np.abs(weighting_response(f, weighting)) - 1))
        assert streaming_gain_error(weighting, fs) == pytest.approx(expected, rel=1e-9)


def test_streaming_filter_refuses_low_rates():
    with pytest.raises(ValueError, match=r"fs = 200 Hz is too low.*limit 1 %"):
        WeightingFilter("Wk", 200.0)


def test_streaming_batch_equals_single(rng):
    x = rng.normal(size=(500, 3))
    batch = WeightingFilter("Wk", 2000.0, batch_shape=(3,)).filter(x)
    for i in range(3):
        single = WeightingFilter("Wk", 2000.0).filter(x[:, i])
        np.testing.assert_allclose(batch[:, i], single, rtol=1e-9, atol=1e-13)
    filt = WeightingFilter("Wk", 2000.0, batch_shape=(3,))
    filt.filter(x)
    filt.reset(np.array([True, False, True]))
    assert np.all(filt.state[[0, 2]] == 0) and np.any(filt.state[1] != 0)


@pytest.mark.parametrize("fs", [100.0, 200.0, 1000.0])
@pytest.mark.parametrize("f", [0.5, 1.0, 4.0, 10.0, 31.5])
def test_weighted_rms_of_unit_sine(fs, f):
    if f > 0.4 * fs:
        pytest.skip("above the record's useful band")
    t = np.arange(0, 120.0, 1 / fs)
    a = np.sin(2 * np.pi * f * t)
    expected = WK_TABLE.get(f, None)
    expected = expected / 1000 if expected else abs(weighting_response(f))
    assert weighted_rms(a, fs) == pytest.approx(expected / np.sqrt(2), rel=0.01)


def test_vdv_of_a_sine():
    fs, f, seconds = 500.0, 4.0, 60.0
    t = np.arange(0, seconds, 1 / fs)
    # integral of sin^4 over whole periods is 3T/8
    expected = (WK_TABLE[4.0] / 1000) * (3 * seconds / 8) ** 0.25
    assert vdv(np.sin(2 * np.pi * f * t), fs) == pytest.approx(expected, rel=0.01)


def test_vdv_of_a_constant_is_nearly_zero():
    # Wk has no DC gain: a constant acceleration (e.g. gravity) carries no dose beyond
    # the high-pass filter's start-up transient.
    fs = 200.0
    const = vdv(np.ones(int(60 * fs)), fs)
    sine = vdv(np.sin(2 * np.pi * 4.0 * np.arange(0, 60, 1 / fs)), fs)
    assert const < 0.5 * sine


def test_a_record_with_gravity_reads_as_its_vibration(tmp_path, capsys, rng):
    """An accelerometer at rest reads 1 g: a record of it (here in g, as loggers write)
    gives the figures of the vibration alone, and says that its mean was taken off. The
    8 Hz sine in it carries ISO's Wk factor (1.036), as without gravity. Before, 1 g
    read a_w 0.07 m/s² as 0.28 and VDV 0.22 as 3.5 in a 60-s ride."""
    import json

    from conftest import call_main

    from rail_env import comfort

    fs = 500.0
    t = np.arange(0, 60, 1 / fs)
    vibration = 0.2 * np.sin(2 * np.pi * 8.0 * t) + 0.05 * rng.normal(size=t.size)
    plain = write_record(tmp_path / "plain.csv", t, vibration)
    in_g = tmp_path / "logger.csv"
    rows = "".join(f"{x:.17g},{1 + a / 9.80665:.17g}\n" for x, a in zip(t, vibration, strict=True))
    in_g.write_text("time,az (g)\n" + rows)
    figures = {}
    for name, path in (("plain", plain), ("in_g", in_g)):
        res = call_main(capsys, comfort.main, str(path), "--column", "az", "--json")
        assert res.returncode == 0, res.stderr
        figures[name] = json.loads(res.stdout)
    assert figures["in_g"]["mean_removed"] == pytest.approx(9.80665, rel=1e-4)
    for key in ("weighted_rms_accel", "vdv", "mtvv", "crest_factor", "en12299_n_mv_vertical"):
        assert figures["in_g"][key] == pytest.approx(figures["plain"][key], rel=1e-9), key
    sine = ride_comfort_of(0.2 * np.sin(2 * np.pi * 8.0 * t) + 9.80665, fs)
    assert sine * np.sqrt(2) / 0.2 == pytest.approx(WK_TABLE[8.0] / 1000, rel=5e-3)
    text = call_main(capsys, comfort.main, str(in_g), "--column", "az").stdout
    assert "the record's mean, 9.807 m/s² (1.000 g: an accelerometer's gravity" in text
    # The same record in g with no unit in its header, read in m/s²: a mean of 1 says so.
    unlabelled = tmp_path / "unlabelled.csv"
    unlabelled.write_text(in_g.read_text().replace("az (g)", "az"))
    said = call_main(capsys, comfort.main, str(unlabelled), "--column", "az", "--json")
    assert "warning: a mean of 1 m/s² is an accelerometer's 1 g, if the column is in g" in (
        said.stderr
    )
    assert json.loads(said.stdout)["weighted_rms_accel"] == pytest.approx(
        figures["plain"]["weighted_rms_accel"] / 9.80665, rel=1e-9
    )
    assert "warning" not in call_main(capsys, comfort.main, str(plain), "--column", "az").stderr
    in_mm = write_record(tmp_path / "mm.csv", t, 1000 * vibration, header="time,az")
    said = call_main(capsys, comfort.main, str(in_mm), "--column", "az").stderr
    assert "is beyond any ride's" in said and "name its unit in the header, 'az (mm/s²)'" in said


def ride_comfort_of(accel, fs):
    from rail_env.comfort import ride_comfort

    return ride_comfort(accel, fs)["weighted_rms_accel"]


def sperling_b(f):
    """Sperling's vertical weighting B(f), written out (EN 12299 Annex, UIC 513)."""
    return 0.588 * np.sqrt(
        (1.911 * f**2 + (0.25 * f**2) ** 2)
        / ((1 - 0.277 * f**2) ** 2 + (1.563 * f - 0.0368 * f**3) ** 2)
    )


@pytest.mark.parametrize("f", [0.7, 1.0, 3.0, 8.0, 20.0])
def test_sperling_of_a_sine(f):
    """Whole cycles of a sine on the record's spectral lines: its Wz is exact (1e-15
    measured), so B(f) off by 1e-6 would fail."""
    fs, amp = 200.0, 0.3  # m/s²
    t = np.arange(0, 60.0, 1 / fs)
    expected = ((100 * amp) ** 2 / 2 * sperling_b(f) ** 2) ** (1 / 6.67)
    assert sperling_wz(amp * np.sin(2 * np.pi * f * t), fs) == pytest.approx(expected, rel=1e-9)


def test_iso_2631_s_limits_of_the_basic_method():
    """ISO 2631-1 6.2.1 and 6.3.3, typed in: a_w alone may understate a record whose
    crest factor is above 9, or MTVV / a_w above 1.5, or VDV / (a_w T^(1/4)) above 1.75;
    each limit met exactly is still the basic method's."""
    from rail_env.comfort import beyond_basic_method

    a_w, seconds = 0.25, 16.0  # T^(1/4) = 2; the ratios exact in binary
    quiet = {"a_w": a_w, "vdv_value": 1.7 * a_w * 2, "mtvv_value": 1.4 * a_w, "crest": 8.0}
    assert not beyond_basic_method(**quiet, duration=seconds)
    for key, at_limit in (("crest", 9.0), ("mtvv_value", 1.5 * a_w), ("vdv_value", 1.75 * a_w * 2)):
        assert not beyond_basic_method(**{**quiet, key: at_limit}, duration=seconds), key
        assert beyond_basic_method(**{**quiet, key: at_limit * 1.001}, duration=seconds), key


def test_comfort_bad_inputs():
    with pytest.raises(ValueError, match=r"unknown weighting 'Wz'.*'Wk', 'Wb', 'Sperling'"):
        weighted_rms(np.ones(10), 100.0, "Wz")
    with pytest.raises(ValueError, match=r"'Sperling' for ISO 2631-1's .* valid: \['Wk', 'Wb'\]"):
        ride_comfort(np.ones(100), 100.0, "Sperling")
    with pytest.raises(ValueError, match="NaN"):
        weighted_rms(np.array([0.0, np.nan, 1.0]), 100.0)
    with pytest.raises(ValueError, match="fs must be"):
        vdv(np.ones(10), 0.0)
    with pytest.raises(ValueError, match="1-D"):
        sperling_wz(np.ones((3, 3)), 100.0)
    assert np.isnan(sperling_wz(np.array([0.1, -0.2, 0.3]), 100.0))  # lines 0 and 33 Hz only
    record = np.sin(np.arange(400) / 200.0 * 2 * np.pi * 5.0)
    for bad in (True, "200", None):  # True ran at 1 Hz; "200" and None were TypeErrors
        with pytest.raises(ValueError, match="fs must be a positive sampling rate in Hz"):
            weighted_rms(record, bad)
    with pytest.raises(ValueError, match="tau must be a finite time"):
        mtvv(record, 200.0, tau=True)
    for rate in (np.int64(200), np.float32(200.0)):  # a NumPy rate is its number
        assert weighted_rms(record, rate) == weighted_rms(record, 200.0)
    # A corrupt value: its fourth power (VDV) overflowed, and ride_comfort ended in a
    # StopIteration placing an infinite N_MV on EN 12299's scale.
    corrupt = record.copy()
    corrupt[17] = 1e300
    with pytest.raises(ValueError, match=r"reaches 1e\+300 m/s² at sample 17 \(0.085 s into"):
        ride_comfort(corrupt, 200.0)
    figures = ride_comfort(9e5 * record, 200.0)  # near the largest accepted: all finite
    assert all(math.isfinite(v) for v in figures.values() if isinstance(v, float))
    # The measures themselves take any finite record, as evaluate.py's of simulated rides
    # need (an env's 1000-m step, warned of as mm given for m, rides to 2.8e6 m/s²).
    assert weighted_rms(1e7 * record, 200.0) == pytest.approx(1e7 * weighted_rms(record, 200.0))
    with np.errstate(over="ignore", invalid="ignore"):  # 1e200 squared overflows
        assert mean_comfort_vertical(np.full(2000, 1e200), 100.0)["scale"] == "very uncomfortable"


def test_running_rms_and_mtvv_of_a_sine_and_a_pulse_are_iso_2631_1_s_integrals():
    """ISO 2631-1 eq. (4), closed forms: over a whole number of periods a sine's running
    RMS is A / sqrt(2); a pulse of A for d < tau gives an MTVV of A sqrt(d / tau)."""
    fs, amplitude = 200.0, 2.0
    t = np.arange(0, 10, 1 / fs)
    sine = amplitude * np.sin(2 * np.pi * 5.0 * t)  # its peaks on samples
    run = running_rms(sine, fs, weighting=None)  # tau = 1 s: five periods
    np.testing.assert_allclose(run[int(fs) - 1 :], amplitude / np.sqrt(2), rtol=1e-12)
    assert np.all(run[: int(fs) - 1] < amplitude / np.sqrt(2))  # the window still filling
    assert mtvv(sine, fs, weighting=None) == pytest.approx(amplitude / np.sqrt(2), rel=1e-12)
    assert crest_factor(sine, fs, weighting=None) == pytest.approx(np.sqrt(2), rel=1e-12)
    for d, tau in ((0.25, 1.0), (0.1, 0.5), (0.5, 2.0)):
        pulse = np.zeros(t.size)
        pulse[400 : 400 + round(d * fs)] = amplitude
        assert mtvv(pulse, fs, weighting=None, tau=tau) == pytest.approx(
            amplitude * np.sqrt(d / tau), rel=1e-12
        )
    # weighted: once the filter has settled, the ISO table's factor at 8 Hz (eight
    # periods a window; the switched-on sine's transient may exceed it at first)
    wk_sine = np.sin(2 * np.pi * 8.0 * np.arange(0, 20, 1 / 400.0))
    settled = running_rms(wk_sine, 400.0)[4000:6000]  # 10-15 s
    np.testing.assert_allclose(settled, WK_TABLE[8.0] / 1000 / np.sqrt(2), rtol=5e-3)
    for tau in (0.0, -1.0, np.nan, np.inf, 1e-4):  # 1e-4 s: under one sample at 200 Hz
        with pytest.raises(ValueError, match="tau must be a finite time of at least one sample"):
            running_rms(sine, fs, weighting=None, tau=tau)
    assert np.isnan(crest_factor(np.zeros(10), fs, weighting=None))


def test_en12299_mean_comfort_vertical_term():
    """EN 12299's mean comfort, vertical term: 6 times the 95th percentile of the 5-s RMS
    values of the Wb-weighted acceleration (worked out here by hand)."""
    fs = 200.0
    t = np.arange(0, 300, 1 / fs)
    for f in (1.0, 4.0, 10.0):  # a steady sine: every interval's RMS is A |Wb(f)| / sqrt 2
        figures = mean_comfort_vertical(0.5 * np.sin(2 * np.pi * f * t), fs)
        expected = 6 * 0.5 / np.sqrt(2) * wb_formula(f)
        assert figures["intervals"] == 60
        assert figures["n_mv_vertical"] == pytest.approx(expected, rel=1e-3)
        assert figures["a_zp95"] == pytest.approx(expected / 6, rel=1e-3)
    # Interval k (k = 1..60) a sine of amplitude k/100 (20 periods): its RMS k/100/sqrt 2.
    # Sorted, the 95th percentile lies 0.95 * 59 = 56.05 places in: 57.05/100/sqrt 2.
    amplitude = np.repeat(np.arange(1, 61) / 100, round(5 * fs))
    figures = mean_comfort_vertical(amplitude * np.sin(2 * np.pi * 4.0 * t), fs, weighting=None)
    assert figures["a_zp95"] == pytest.approx(0.5705 / np.sqrt(2), rel=1e-9)
    # Only whole intervals count; under one, nothing is defined.
    assert mean_comfort_vertical(np.ones(round(7.5 * fs)), fs, None)["intervals"] == 1
    assert mean_comfort_vertical(np.ones(round(4.9 * fs)), fs, None) == {
        "intervals": 0,
        "zone_n_mv_vertical": [],
        "a_zp95": None,
        "n_mv_vertical": None,
        "scale": None,
    }
    # A 12-min record: two whole 5-min zones (the last 2 min left out), each its own
    # percentile; the headline is the worse zone. Zone 1 RMS 0.1, zone 2 RMS 0.3.
    long = np.r_[np.full(round(300 * fs), 0.1), np.full(round(420 * fs), 0.3)]
    long[::2] *= -1
    figures = mean_comfort_vertical(long, fs, weighting=None)
    assert figures["intervals"] == 120
    assert figures["zone_n_mv_vertical"] == pytest.approx([0.6, 1.8], rel=1e-12)
    assert figures["n_mv_vertical"] == pytest.approx(1.8, rel=1e-12)
    assert figures["scale"] == "comfortable"
    # EN 12299's scale of N_MV: < 1, 1-2, 2-4, 4-5, >= 5
    square = np.sign(np.sin(2 * np.pi * 2.0 * t + 0.1))  # RMS 1
    for n_mv, label in (
        (0.5, "very comfortable"),
        (1.5, "comfortable"),
        (3.0, "medium"),
        (4.5, "uncomfortable"),
        (6.0, "very uncomfortable"),
    ):
        figures = mean_comfort_vertical(square * n_mv / 6, fs, weighting=None)
        assert figures["n_mv_vertical"] == pytest.approx(n_mv, rel=1e-12)
        assert figures["scale"] == label


def write_record(path, t, accel, header="time (s),az (m/s^2),note"):
    rows = "".join(f"{ti:.17g},{a:.17g},x\n" for ti, a in zip(t, accel, strict=True))
    path.write_text(f"# a record exported by a data logger\n{header}\n{rows}")
    return path


def test_comfort_of_a_measured_record_from_the_command_line(tmp_path, capsys):
    """python -m rail_env.comfort on CSV records: an 8 Hz sine carries ISO's Wk factor
    (1.036) and passes ISO's limits for a_w alone; a shock does not."""
    import json

    from conftest import call_main

    from rail_env import comfort

    fs, t = 200.0, np.arange(0, 20, 1 / 200.0)
    sine = np.sin(2 * np.pi * 8.0 * t)
    path = write_record(tmp_path / "sine.csv", t, sine)
    res = call_main(capsys, comfort.main, str(path), "--column", "az", "--json")
    figures = json.loads(res.stdout)
    assert res.returncode == 0 and figures["fs"] == fs and figures["duration"] == 20.0
    assert figures["weighted_rms_accel"] * np.sqrt(2) == pytest.approx(
        WK_TABLE[8.0] / 1000, rel=5e-3
    )
    assert figures["mtvv"] == pytest.approx(figures["weighted_rms_accel"], rel=2e-2)
    assert figures["basic_method_enough"] is True
    # EN 12299's vertical term, Wb-weighted whatever --weighting: 4 intervals of 5 s
    assert figures["en12299_intervals"] == 4
    assert figures["en12299_n_mv_vertical"] == pytest.approx(
        6 / np.sqrt(2) * wb_formula(8.0), rel=5e-3
    )
    text = call_main(capsys, comfort.main, str(path), "--column", "az").stdout
    assert "EN 12299 (Wb), 4 5-s intervals: a_zP95" in text and "a 5-min zone of 60" in text
    # Wz of the sine from REFERENCE §2's B(f), in cm/s²: 3.14, so on Sperling's scale
    # between 3 (strong but tolerable) and 3.25 (very irregular)
    f = 8.0
    b_f = 0.588 * np.sqrt(
        (1.911 * f**2 + (0.25 * f**2) ** 2)
        / ((1 - 0.277 * f**2) ** 2 + (1.563 * f - 0.0368 * f**3) ** 2)
    )
    wz = (100.0**2 / 2 * b_f**2) ** (1 / 6.67)
    assert 3 < wz < 3.25 and figures["sperling_wz"] == pytest.approx(wz, rel=5e-3)
    assert (
        f"Sperling Wz            {figures['sperling_wz']:.4g}: between 3 (strong but "
        "tolerable) and 3.25 (very irregular) on its scale"
    ) in text
    # An accelerometer's record in g (standard gravity, 9.80665 m/s²): the same figures
    in_g = write_record(tmp_path / "in_g.csv", t, sine / 9.80665, "time (s),az (g),note")
    res = call_main(capsys, comfort.main, str(in_g), "--column", "az", "--json")
    assert json.loads(res.stdout)["weighted_rms_accel"] == pytest.approx(
        figures["weighted_rms_accel"], rel=1e-12
    )
    tabbed = tmp_path / "sine.tsv"  # a logger's tab-separated export: the same figures
    tabbed.write_text(path.read_text().replace(",", "\t"))
    res = call_main(capsys, comfort.main, str(tabbed), "--column", "az", "--json")
    assert json.loads(res.stdout)["weighted_rms_accel"] == figures["weighted_rms_accel"]
    unicode = tmp_path / "sine.txt"  # a spreadsheet's "Unicode text": UTF-16, marked
    unicode.write_bytes(tabbed.read_text().encode("utf-16"))
    res = call_main(capsys, comfort.main, str(unicode), "--column", "az", "--json")
    assert json.loads(res.stdout)["weighted_rms_accel"] == figures["weighted_rms_accel"]
    # a time column in ms read as s: 200 Hz is 0.2 Hz, refused; 1 kHz is 1 Hz, noted
    in_ms = write_record(tmp_path / "ms.csv", 1000 * t[:400], sine[:400], "time,az,note")
    res = call_main(capsys, comfort.main, str(in_ms), "--column", "az")
    assert res.returncode == 2
    assert "ms.csv: its time column gives 0.2 Hz, too slow for any comfort figure" in res.stderr
    assert "if the column is in milliseconds, name it 'time (ms)'" in res.stderr
    fast = np.arange(0, 20, 0.001)  # 1 kHz, 20 s
    in_ms = write_record(tmp_path / "ms.csv", 1000 * fast, np.sin(8 * fast), "time,az,note")
    text = call_main(capsys, comfort.main, str(in_ms), "--column", "az").stdout
    assert "note: at 1 Hz the record" in text
    assert "; if the time column is in milliseconds, name it 'time (ms)'" in text
    with pytest.raises(ValueError, match="at 0.2 Hz holds no frequency of ISO 2631-1's"):
        comfort.ride_comfort(sine[:400], 0.2)
    one_column = tmp_path / "one.csv"  # decimal commas and no separator: not read as 0
    one_column.write_text("az\n0,5\n-0,25\n0,125\n")
    res = call_main(capsys, comfort.main, str(one_column), "--column", "az", "--fs", "100")
    assert res.returncode == 2 and "one.csv:2: ['0', '5'] holds more numbers" in res.stderr
    semicolons = tmp_path / "sine-de.csv"  # semicolons and decimal commas: the same
    semicolons.write_text(path.read_text().replace(",", ";").replace(".", ","))
    res = call_main(capsys, comfort.main, str(semicolons), "--column", "az", "--json")
    assert json.loads(res.stdout)["weighted_rms_accel"] == figures["weighted_rms_accel"]
    slow = np.arange(0, 720, 1 / 25.0)  # 12 min at 25 Hz: two whole zones
    swell = np.where(slow < 300, 0.1, 0.3) * np.sin(2 * np.pi * 4.0 * slow)
    long_record = write_record(tmp_path / "long.csv", slow, swell)
    text = call_main(capsys, comfort.main, str(long_record), "--column", "az").stdout
    assert "120 5-s intervals in 2 5-min zones, the worst: a_zP95" in text
    assert "N_MV's vertical term by zone: " in text and "a 5-min zone of 60" not in text
    # 25 Hz holds 12.5 Hz at most: below both ISO 2631-1's 80 Hz and Sperling's 30 Hz
    assert (
        "note: at 25 Hz the record holds frequencies up to 12.5 Hz, below the top of ISO "
        "2631-1's comfort range (80 Hz) and of Sperling's band (30 Hz): the figures leave "
        "out any vibration above 12.5 Hz (sample at 160 Hz or faster for the whole range)"
    ) in text
    at_100 = write_record(tmp_path / "at_100.csv", t[::2], sine[::2])  # 50 Hz: ISO's only
    text = call_main(capsys, comfort.main, str(at_100), "--column", "az").stdout
    assert "below the top of ISO 2631-1's comfort range (80 Hz): the figures leave" in text
    text = call_main(capsys, comfort.main, str(path), "--column", "az").stdout  # 200 Hz
    assert "the record holds frequencies" not in text
    bare = tmp_path / "bare.csv"  # no time column: the rate given
    bare.write_text("az\n" + "".join(f"{a:.17g}\n" for a in sine))
    res = call_main(capsys, comfort.main, str(bare), "--column", "AZ", "--fs", "200", "--json")
    assert json.loads(res.stdout)["weighted_rms_accel"] == figures["weighted_rms_accel"]
    # --fs with a time column: the same rate (its rows were used, the column unread)
    res = call_main(capsys, comfort.main, str(path), "--column", "az", "--fs", "200", "--json")
    assert json.loads(res.stdout)["weighted_rms_accel"] == figures["weighted_rms_accel"]
    shock = np.where((t > 5) & (t < 5.2), 5.0 * np.sin(2 * np.pi * 5.0 * t), 0.0)
    res = call_main(
        capsys, comfort.main, str(write_record(tmp_path / "shock.csv", t, shock)), "--column", "az"
    )
    assert res.returncode == 0 and "past a limit, so quote MTVV and VDV with a_w" in res.stdout
    quiet = write_record(tmp_path / "quiet.csv", t[:50], np.zeros(50))  # said "past a limit"
    res = call_main(capsys, comfort.main, str(quiet), "--column", "az")
    assert "a_w is 0 (an all-zero record), so no ratio is defined" in res.stdout
    assert "shorter than MTVV's 1-s window" in res.stdout  # 0.25 s
    assert "EN 12299 mean comfort: undefined, the record is shorter than one 5-s" in res.stdout
    res = call_main(capsys, comfort.main, str(quiet), "--column", "az", "--json")
    assert json.loads(res.stdout)["mtvv_ratio"] is None  # JSON has no NaN
    # A measured file's own column names; 5 samples (0.025 s): no line in 0.5-30 Hz
    named = write_record(tmp_path / "named.csv", t[:5], sine[:5], "t (s),az (m/s2)")
    res = call_main(capsys, comfort.main, str(named), "--column", "az", "--time-column", "T")
    assert res.returncode == 0 and "200 Hz (0.025 s)" in res.stdout
    assert "Sperling Wz is undefined: no frequency line" in res.stdout
    res = call_main(capsys, comfort.main, str(path), "--column", "az")
    assert "Sperling Wz is undefined" not in res.stdout
    uneven = t.copy()
    uneven[100:] += 0.001
    for args, message in (
        ((write_record(tmp_path / "uneven.csv", uneven, sine), "--column", "az"), "not uniform"),
        (
            (write_record(tmp_path / "ft.csv", t, sine, "time (s),az (ft/s²),n"), "--column", "az"),
            "column 'az (ft/s²)' is in 'ft/s²'; the record is read in m/s², from a column in",
        ),
        (
            (write_record(tmp_path / "G.csv", t, sine, "time (s),az (G),note"), "--column", "az"),
            "column 'az (G)' is in 'G'",
        ),
        ((path,), "missing column(s) ['accel']; the header must name 'time' (s) and 'accel'"),
        ((path, "--column", "az", "--fs", "-1"), "--fs must be a sampling rate > 0 Hz"),
        # the record's own 200 Hz, read as 100 Hz (every figure of another record)
        (
            (path, "--column", "az", "--fs", "100"),
            "--fs 100 Hz, but the record's time column 'time' is sampled at 200 Hz",
        ),
        ((path, "--column", "time"), "--column 'time' names the acceleration"),
        ((path, "--column", "az", "--time-column", "az"), "--column 'az' names the accel"),
        ((bare, "--column", "az"), "or give --fs (Hz) for a record without a time column"),
    ):
        res = call_main(capsys, comfort.main, *map(str, args))
        assert res.returncode == 2 and message in res.stderr, res.stderr
    # uneven steps with --fs: the rows taken as uniform, as the message above offers, and
    # so are the rows of a time column that starts again (records joined end to end)
    restarting = write_record(tmp_path / "restarting.csv", np.r_[t, t], np.r_[sine, sine])
    for record in (tmp_path / "uneven.csv", restarting):
        res = call_main(capsys, comfort.main, str(record), "--column", "az", "--fs", "200")
        assert res.returncode == 0 and "samples at 200 Hz" in res.stdout, res.stderr


def test_the_command_line_prints_its_units_in_any_locale(tmp_path):
    """Under an ASCII locale printing m/s² ended the command in UnicodeEncodeError,
    after its work: as standard error does, standard output now shows a character its
    encoding lacks as an escape."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    t = np.arange(0, 4, 1 / 200.0)
    path = write_record(tmp_path / "sine.csv", t, np.sin(2 * np.pi * 8.0 * t))
    env = {**os.environ, "LC_ALL": "C", "LANG": "C", "PYTHONCOERCECLOCALE": "0"}
    env.pop("PYTHONUTF8", None)
    res = subprocess.run(
        [sys.executable, "-X", "utf8=0", "-m", "rail_env.comfort", str(path), "--column", "az"],
        cwd=Path(__file__).resolve().parent.parent,
        env=env,
        capture_output=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr.decode(errors="replace")
    assert b"a_w (weighted RMS)" in res.stdout and b" m/s\\xb2\n" in res.stdout


def test_sperling_scale_names_the_marks_of_the_reference():
    """REFERENCE §2: 1 just noticeable, 2 clearly noticeable, 2.5 more pronounced but not
    unpleasant, 3 strong but tolerable, 3.25 very irregular, 3.5 extremely irregular /
    unpleasant, 4 extremely unpleasant."""
    from rail_env.comfort import sperling_scale

    assert sperling_scale(1.0) == "1 (just noticeable)"
    assert sperling_scale(2.4996) == "2.5 (more pronounced but not unpleasant)"  # as printed
    assert sperling_scale(2.499).startswith("between 2 ")
    assert sperling_scale(3.1) == "between 3 (strong but tolerable) and 3.25 (very irregular)"
    assert sperling_scale(3.7) == (
        "between 3.5 (extremely irregular, unpleasant) and 4 (extremely unpleasant)"
    )
    assert sperling_scale(0.4) == "below 1 (just noticeable)"
    assert sperling_scale(5.0) == "above 4 (extremely unpleasant)"
    assert sperling_scale(float("nan")) is None  # an undefined Wz has no place


def test_a_record_timed_in_unix_seconds_reads_at_its_rate(tmp_path, capsys):
    """A logger's Unix times (1.7e9 s, written to the millisecond) were refused as uneven:
    a float resolves them to 2.4e-7 s. The record reads at 1000 Hz and gives the figures
    of the same record timed from 0."""
    import json

    from conftest import call_main

    from rail_env import comfort

    n, t0 = 20_000, 1_703_431_234
    accel = [f"{0.1 * np.sin(2 * np.pi * 2.0 * i / 1000):.6f}" for i in range(n)]
    figures = {}
    for name, start in (("unix", t0), ("zero", 0)):
        path = tmp_path / f"{name}.csv"
        path.write_text(
            "time,az\n" + "".join(f"{start + i / 1000:.3f},{a}\n" for i, a in enumerate(accel))
        )
        res = call_main(capsys, comfort.main, str(path), "--column", "az", "--json")
        assert res.returncode == 0, res.stderr
        figures[name] = json.loads(res.stdout)
    assert figures["unix"]["fs"] == 1000.0
    for key in ("weighted_rms_accel", "vdv", "mtvv", "sperling_wz"):
        assert figures["unix"][key] == pytest.approx(figures["zero"][key], rel=1e-9), key
