"""LQG with the track's spectrum: the track model, its discretisation, the filter, the cost."""

import gymnasium as gym
import numpy as np
import pytest

import rail_env  # noqa: F401
from agents import LQGController, LQRController, make_controller, observation_for
from agents.lqg import MODEL_ERROR, OBSERVATION_NOISE, track_step_model
from agents.rollout import run_episodes
from rail_env.envs.core import sensor_noise_rms
from rail_env.scenarios import eval_seeds
from rail_env.tracks import SPECTRA, psd, velocity_model, wavelength_band

FULL = {"placement": "secondary", "actuator": "ideal", "track": "random", "observation": "full"}


@pytest.mark.parametrize("spectrum", SPECTRA)
@pytest.mark.parametrize("speed", [10.0, 30.0, 60.0])
def test_velocity_model_follows_the_spectrum_inside_its_band(spectrum, speed):
    """The model's PSD is the spectrum's in time (REFERENCE.md section 3, differentiated)
    times a first-order cut at each edge of the band, f² / (f² + f_lo²) and f_hi² /
    (f² + f_hi²), exactly; inside the band, away from its edges, within 7 %."""
    f_mat, g, h = velocity_model(spectrum, speed)
    assert np.all(np.linalg.eigvals(f_mat).real < 0)  # stationary
    longest, shortest = wavelength_band(spectrum)[::-1]
    f_lo, f_hi = speed / longest, speed / shortest  # Hz
    eye = np.eye(len(g))

    def ratio(freqs):
        model = [2 * abs(h @ np.linalg.solve(2j * np.pi * f * eye - f_mat, g)) ** 2 for f in freqs]
        target = (2 * np.pi * freqs) ** 2 * psd(spectrum, freqs / speed) / speed
        return np.array(model) / target

    inside = np.geomspace(4 * f_lo, f_hi / 4, 25)
    np.testing.assert_allclose(ratio(inside), 1.0, atol=0.07)
    freqs = np.geomspace(f_lo / 10, 10 * f_hi, 60)
    cuts = freqs**2 / (freqs**2 + f_lo**2) * f_hi**2 / (freqs**2 + f_hi**2)
    np.testing.assert_allclose(ratio(freqs), cuts, rtol=1e-12)


def test_track_step_model_matches_the_integrated_ou_process():
    """Velocity an Ornstein-Uhlenbeck process: closed-form moments of it and its integral."""
    lam, sigma = 3.0, 0.7
    offsets = np.linspace(0.0, 0.01, 11)
    m = track_step_model(np.array([[-lam]]), np.array([sigma]), np.ones(1), offsets)
    dt = offsets[-1]
    np.testing.assert_allclose(m.transition, [[np.exp(-lam * dt)]], rtol=1e-12)
    np.testing.assert_allclose(m.level_change[:, 0], (1 - np.exp(-lam * offsets)) / lam, rtol=1e-9)

    def cov_levels(s, t):  # Cov(rho(s), rho(t)), s <= t, from xi(0) = 0
        e = np.exp(-lam * (t - s))
        integral = (
            s
            - (1 - np.exp(-lam * s)) / lam
            - e * (1 - np.exp(-lam * s)) / lam
            + e * (1 - np.exp(-2 * lam * s)) / (2 * lam)
        )
        return sigma**2 / lam**2 * integral

    nl = offsets.size
    for a in range(nl):
        for b in range(a, nl):
            assert m.noise_cov[a, b] == pytest.approx(
                cov_levels(offsets[a], offsets[b]), rel=1e-6, abs=1e-22
            )
    var_xi = sigma**2 * (1 - np.exp(-2 * lam * dt)) / (2 * lam)
    cross = (
        sigma**2 / lam * ((1 - np.exp(-lam * dt)) / lam - (1 - np.exp(-2 * lam * dt)) / (2 * lam))
    )
    assert m.noise_cov[nl, nl] == pytest.approx(var_xi, rel=1e-9)
    assert m.noise_cov[nl - 1, nl] == pytest.approx(cross, rel=1e-6)
    assert m.stationary_cov[0, 0] == pytest.approx(sigma**2 / (2 * lam), rel=1e-12)
    with pytest.raises(ValueError, match="evenly spaced"):
        track_step_model(np.array([[-lam]]), np.ones(1), np.ones(1), np.array([0.0, 1.0, 3.0]))
    with pytest.raises(ValueError, match="stable"):  # a random-walk velocity has no variance
        track_step_model(np.zeros((1, 1)), np.ones(1), np.ones(1), offsets)


def test_joint_lqr_keeps_the_plant_gain():
    """The track is not controllable: the joint LQR's feedback on the bogie is the LQR's
    (Riccati block structure), the track only adds a feedforward."""
    env = gym.make("QuarterBogie-v0", **FULL)
    lqg = LQGController.from_env(env)
    lqr = LQRController.from_env(env, weight_scale=1.0)
    np.testing.assert_allclose(lqg.gain[:, : lqg.n_plant], lqr.gain, rtol=1e-6, atol=1e-9)
    assert np.abs(lqg.gain[:, lqg.n_plant :]).max() > 0


def test_filter_recovers_the_track_velocity():
    env = gym.make("QuarterBogie-v0", **FULL)
    lqg = LQGController.from_env(env)
    obs, _ = env.reset(seed=eval_seeds(1)[0])
    track = env.unwrapped.sim.tracks[0]
    estimate, true = [], []
    for k in range(600):
        action, _ = lqg.predict(obs, episode_start=np.array([k == 0]))
        t = k * env.unwrapped.config.dt
        estimate.append(float(lqg.track_velocity()[0]))
        # the reference: the track's own level, differentiated
        true.append(float(np.diff(track.level(np.array([t - 1e-4, t + 1e-4])))[0] / 2e-4))
        obs, *_ = env.step(action)
    estimate, true = np.array(estimate[50:]), np.array(true[50:])
    assert np.corrcoef(estimate, true)[0, 1] > 0.99
    # measured: correlation 0.998, RMS error 6.7 % of the velocity's spread
    assert np.sqrt(np.mean((estimate - true) ** 2)) < 0.1 * true.std()


@pytest.mark.parametrize("observation", ["full", "sensors"])
@pytest.mark.parametrize(
    ("actuator", "randomize_params"), [("ideal", False), ("hydraulic", False), ("ideal", True)]
)
def test_lqg_has_the_lowest_cost_of_the_baselines_on_real_spectra(
    actuator, randomize_params, observation
):
    # the servo's nonlinearity and +-10 % parameters: model errors the filter must survive
    seeds = eval_seeds(4, 2000)
    costs = {}
    for name in ("pid", "lqr", "lqg"):
        kw = {**FULL, "actuator": actuator, "randomize_params": randomize_params}
        kw["observation"] = observation if name == "lqg" else observation_for(name)
        ctrl = make_controller(name, gym.make("QuarterBogie-v0", **kw))
        costs[name] = -run_episodes(ctrl, kw, seeds).returns.mean()
    assert costs["lqg"] < min(costs["pid"], costs["lqr"]), costs


def test_lqg_resets_its_track_estimate_per_row():
    env = gym.make("QuarterBogie-v0", **FULL)
    lqg = LQGController.from_env(env)
    rng = np.random.default_rng(0)
    obs = rng.normal(scale=0.1, size=(5, 2, env.observation_space.shape[0]))
    for o in obs[:4]:
        lqg.predict(o)
    out, _ = lqg.predict(obs[4], episode_start=np.array([True, False]))
    fresh = LQGController.from_env(env)
    assert out[0] == pytest.approx(fresh.predict(obs[4][:1])[0][0])  # row 0 forgot the track
    assert np.all(lqg._track[0] == 0) and np.any(lqg._track[1] != 0)


def test_lqg_bad_input():
    env = gym.make("QuarterBogie-v0", **FULL)
    with pytest.raises(ValueError, match="unknown reward term"):
        LQGController.from_env(env, design_weights={"comfrot": 1.0})
    stiff = LQGController.from_env(env, design_weights={"effort": 0.005})
    assert stiff.design_weights.effort == 0.005
    assert stiff.design_weights.comfort == env.unwrapped.config.reward_weights.comfort


def test_design_for_a_cheaper_force_trades_effort_for_comfort():
    seeds = eval_seeds(2, 3000)
    env = gym.make("QuarterBogie-v0", **FULL)
    base = run_episodes(LQGController.from_env(env), FULL, seeds)
    cheap = run_episodes(LQGController.from_env(env, design_weights={"effort": 0.005}), FULL, seeds)
    assert cheap.weighted_rms_accel().mean() < base.weighted_rms_accel().mean()
    assert -cheap.returns.mean() > -base.returns.mean()  # worse on the env's own cost


@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
def test_sensors_filter_recovers_the_state_and_the_track(actuator):
    env = gym.make("QuarterBogie-v0", placement="secondary", actuator=actuator, track="random")
    lqg = LQGController.from_env(env)
    obs, _ = env.reset(seed=eval_seeds(1, 10)[0])
    track = env.unwrapped.sim.tracks[0]
    estimate, true, velocity, true_velocity = [], [], [], []
    for k in range(600):
        action, _ = lqg.predict(obs, episode_start=np.array([k == 0]))
        t = k * env.unwrapped.config.dt
        estimate.append(lqg.state_estimate()[0, :6].copy())
        velocity.append(float(lqg.track_velocity()[0]))
        true_velocity.append(float(np.diff(track.level(np.array([t - 1e-4, t + 1e-4])))[0] / 2e-4))
        obs, _, _, _, info = env.step(action)
        # the reference: the env's true state, relative to the track (s of the next step)
        true.append(np.r_[info["state"][:3] - info["track"], info["state"][3:6]])
    estimate, true = np.array(estimate[51:]), np.array(true[50:-1])
    for j in range(6):  # relative displacements, velocities; measured >= 0.99 with the servo
        assert np.corrcoef(estimate[:, j], true[:, j])[0, 1] > 0.98, j
    assert np.corrcoef(velocity[50:], true_velocity[50:])[0, 1] > 0.99


@pytest.mark.parametrize("observation", ["full", "sensors"])
def test_the_observation_is_relative_to_the_track(observation):
    """What the LQG filter relies on: a level shift of track and bogie together leaves
    the observation as it is, and it does not read the step's weighted acceleration."""
    from rail_env.envs.core import BogieBatch, EnvConfig

    sim = BogieBatch(EnvConfig(observation=observation), 1)
    rows = sim.outputs[0][: sim.obs_dim]
    n, nf = sim._n, sim._nf
    shift = np.zeros(rows.shape[1])
    shift[:3], shift[n + nf + 1] = 1.0, 1.0  # the three masses and the track level
    np.testing.assert_allclose(rows @ shift, 0.0, atol=1e-12)
    np.testing.assert_array_equal(rows[:, n + nf], 0.0)


def test_lqg_designs_its_filter_for_the_env_s_sensor_noise():
    """The Kalman filter is optimal for the noise it is designed for: in an env with
    noisy sensors the LQG that knows the noise (``from_env`` reads ``sensor_noise``)
    costs less than the same LQG designed for ideal sensors, on held-out tracks. Without
    noise the two are the same controller."""
    seeds = eval_seeds(8, 0)
    costs = {}
    for noise in (0.0, 0.1):
        kw = {"track": "random", "sensor_noise": noise}
        aware = LQGController.from_env(gym.make("QuarterBogie-v0", **kw))
        ideal = LQGController.from_env(gym.make("QuarterBogie-v0", track="random"))
        costs[noise] = [-run_episodes(c, kw, seeds).returns.mean() for c in (aware, ideal)]
        if noise == 0.0:
            np.testing.assert_array_equal(aware.filter_gain, ideal.filter_gain)
    assert costs[0.0][0] == costs[0.0][1]
    assert costs[0.1][0] < 0.95 * costs[0.1][1], costs  # measured 168.8 against 184.2
    assert costs[0.1][0] > costs[0.0][0]  # and noise still costs something


def test_lqg_filter_takes_the_noise_of_each_entry():
    """Noise given by entry: the filter trusts the noisy accelerometer less (a smaller
    gain on it) and the other entries as before."""
    names = gym.make("QuarterBogie-v0").unwrapped.sim.observation_layout.names
    k = names.index("coach_accel")
    ideal = LQGController.from_env(gym.make("QuarterBogie-v0"))
    noisy = LQGController.from_env(gym.make("QuarterBogie-v0", sensor_noise={"coach_accel": 0.2}))
    gain_on = np.abs(noisy.filter_gain[:, k]).sum() / np.abs(ideal.filter_gain[:, k]).sum()
    assert gain_on < 0.5, gain_on


def _riccati_limit(a, b, q, r, s, steps=4000):
    """``X`` of ``X = A'XA - (A'XB + S)(R + B'XB)^-1 (B'XA + S') + Q``, iterated from
    ``Q`` in the model's own units: the finite-horizon recursion whose limit the
    steady-state gains are, written out without the solver or the scaling."""
    x = q.copy()
    for _ in range(steps):
        coupling = a.T @ x @ b + s
        x = a.T @ x @ a - coupling @ np.linalg.solve(r + b.T @ x @ b, coupling.T) + q
        x = 0.5 * (x + x.T)
    return x


@pytest.mark.parametrize("observation", ["full", "sensors"])
def test_lqg_gains_are_the_limits_of_the_riccati_recursions(observation):
    """The control gain is the limit of value iteration on the design model's cost,
    and the filter's the limit of the Kalman covariance recursion (the one-step
    predictor of the track from the bogie's unexplained motion, with its correlated
    noises, for ``full``; the joint state's measurement update for ``sensors``). Both
    recursions converge within 1,000 steps. Measured agreement, relative to the largest
    entry: the filters' 5e-15 and 2e-13, the control gain's 3e-9 (the recursion's own
    rounding in unscaled states, which span metres to m/s²; the solver works in scaled
    ones)."""
    env = gym.make("QuarterBogie-v0", track="random", observation=observation)
    lqg = LQGController.from_env(env)
    m = lqg.model
    ns = m.plant.a.shape[0]
    x = _riccati_limit(m.a, m.b, m.q, m.r, m.n)
    gain = np.linalg.solve(m.r + m.b.T @ x @ m.b, m.b.T @ x @ m.a + m.n.T)
    np.testing.assert_allclose(lqg.gain, gain, rtol=0, atol=1e-7 * np.abs(gain).max())

    w = m.process_noise.copy()
    w[:ns, :ns] += np.diag((MODEL_ERROR * m.state_scale[:ns]) ** 2)  # the model's error
    if observation == "full":
        h, phi = m.a[:ns, ns:], m.a[ns:, ns:]
        p = _riccati_limit(phi.T, h.T, w[ns:, ns:], w[:ns, :ns], w[ns:, :ns])
        expected = (phi @ p @ h.T + w[ns:, :ns]) @ np.linalg.inv(h @ p @ h.T + w[:ns, :ns])
    else:
        c = np.hstack([m.obs_state, np.zeros((m.obs_state.shape[0], m.a.shape[0] - ns))])
        v = np.diag(np.full(c.shape[0], OBSERVATION_NOISE) ** 2)
        p = _riccati_limit(m.a.T, c.T, w, v, np.zeros((m.a.shape[0], c.shape[0])))
        expected = p @ c.T @ np.linalg.inv(c @ p @ c.T + v)
    assert lqg.filter_gain.shape == expected.shape
    np.testing.assert_allclose(
        lqg.filter_gain, expected, rtol=0, atol=1e-9 * np.abs(expected).max()
    )


def test_a_filter_the_schur_solvers_fail_on_is_the_limit_of_its_recursion():
    """The hydraulic secondary at dt = 0.02 s with sensor noise 0.2: python-control's and
    SciPy's solvers both failed to reorder its Schur form (python-control 0.10.2, SciPy
    1.17.1), and LQG (and MPC, which uses its filter) could not be built, so evaluate.py
    stopped. The doubling algorithm's filter is the limit of the Kalman covariance
    recursion, written out as above."""
    from agents.lqg import doubling_dare

    env = gym.make("QuarterBogie-v0", actuator="hydraulic", dt=0.02, sensor_noise=0.2)
    lqg = LQGController.from_env(env)
    m, ns = lqg.model, lqg.n_plant
    w = m.process_noise.copy()
    w[:ns, :ns] += np.diag((MODEL_ERROR * m.state_scale[:ns]) ** 2)
    c = np.hstack([m.obs_state, np.zeros((m.obs_state.shape[0], m.a.shape[0] - ns))])
    names = env.unwrapped.sim.observation_layout.names[: c.shape[0]]
    rms = np.maximum(OBSERVATION_NOISE, sensor_noise_rms(0.2, names))
    v = np.diag(rms**2)
    d = m.state_scale  # the solvers' scaled problem, as state_filter_gain poses it
    a_s, c_s, w_s = m.a * d[None, :] / d[:, None], c * d[None, :], w / np.outer(d, d)
    p = _riccati_limit(m.a.T, c.T, w, v, np.zeros((m.a.shape[0], c.shape[0])), steps=20000)
    expected = p @ c.T @ np.linalg.inv(c @ p @ c.T + v)
    np.testing.assert_allclose(
        lqg.filter_gain, expected, rtol=0, atol=1e-7 * np.abs(expected).max()
    )
    with pytest.raises(ValueError, match="did not converge in 2 steps"):
        doubling_dare(a_s.T, c_s.T, w_s, v, max_iterations=2)


def test_the_doubling_algorithm_solves_the_equations_the_schur_solvers_do(monkeypatch):
    """With both Schur solvers made to fail, LQG's gains (both filters, and with the
    track's cross term) are those they give: the fallback against python-control."""
    from types import SimpleNamespace

    import agents.lqg

    kws = [{"observation": "full"}, {"placement": "both", "actuator": "lag"}]
    designed = [LQGController.from_env(gym.make("QuarterBogie-v0", **kw)) for kw in kws]

    def fails(*args, **kwargs):
        raise ValueError("Reordering failed (made to, here)")

    schur_solvers = SimpleNamespace(dare=fails, ControlArgument=agents.lqg.control.ControlArgument)
    monkeypatch.setattr(agents.lqg, "control", schur_solvers)  # the filters' only
    monkeypatch.setattr(agents.lqg, "solve_discrete_are", fails)
    for kw, schur in zip(kws, designed, strict=True):
        doubled = LQGController.from_env(gym.make("QuarterBogie-v0", **kw))
        scale = np.abs(schur.filter_gain).max()
        np.testing.assert_allclose(doubled.filter_gain, schur.filter_gain, atol=1e-9 * scale)
