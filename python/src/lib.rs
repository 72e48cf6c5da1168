//! # swarmpilot-python
//!
//! The simulator for Python (`import swarmpilot`): this crate is the
//! extension module `swarmpilot._core`, built by maturin; the PettingZoo
//! `ParallelEnv` around it is Python (`python/swarmpilot/__init__.py`).
//!
//! [`BatchedEnv`] is a [`VecEnv`]: `num_envs` episodes stepped in Rust, the
//! whole batch's actions in one NumPy array and its observations, rewards
//! and flags out in others, with no Python object per agent. Seeding is
//! `VecEnv`'s: after `reset(seed)`, env `e` draws its episodes from ChaCha8
//! seeded with `seed`, stream `e`, so a batch of one env and the trainer's
//! env 0 go through the same episodes.
//!
//! Bad input (an unknown scenario, a bad override, a wrong action shape)
//! raises `ValueError` with the simulator's message; nothing panics.

use numpy::ndarray::{Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
};
use pyo3::exceptions::{PyIndexError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use swarmpilot_render::{render_rgb, FlightRecorder};
use swarmpilot_runtime::actor::velocity_action as velocity_head;
use swarmpilot_runtime::OBS_DIM;
use swarmpilot_sim::baselines::TraceEvent;
use swarmpilot_sim::scenario::BUILTIN;
use swarmpilot_sim::{EpisodeMetrics, Scenario, VecEnv, ACTION_DIM};

/// The metrics of a finished episode, by the name Python sees.
const METRIC_NAMES: [&str; 8] = [
    "coverage_rate",
    "mean_inspection_delay_s",
    "energy_j",
    "collisions",
    "zone_violations",
    "episode_return",
    "steps",
    "inspected",
];

fn metric_values(m: &EpisodeMetrics) -> [f64; 8] {
    [
        m.coverage_rate as f64,
        m.mean_inspection_delay_s as f64,
        m.energy_j as f64,
        m.collisions as f64,
        m.zone_violations as f64,
        m.episode_return as f64,
        m.steps as f64,
        m.inspected as f64,
    ]
}

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A Python value as a TOML value (bool, int, float, str, list, dict).
fn to_toml(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(toml::Value::Integer(v.extract().map_err(|_| {
            PyValueError::new_err(format!("scenario override `{key}`: integer out of range"))
        })?));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        return Ok(toml::Value::Table(to_table(d, key)?));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let mut out = Vec::new();
        for (i, x) in v.try_iter()?.enumerate() {
            out.push(to_toml(&x?, &format!("{key}[{i}]"))?);
        }
        return Ok(toml::Value::Array(out));
    }
    // NumPy scalars and other numbers.
    if let Ok(x) = v.extract::<f64>() {
        return Ok(toml::Value::Float(x));
    }
    Err(PyTypeError::new_err(format!(
        "scenario override `{key}`: {} is not a TOML value (bool, int, float, str, list, dict)",
        v.get_type().name()?
    )))
}

fn to_table(d: &Bound<'_, PyDict>, prefix: &str) -> PyResult<toml::Table> {
    let mut t = toml::Table::new();
    for (k, v) in d.iter() {
        let k: String = k
            .extract()
            .map_err(|_| PyTypeError::new_err("scenario override keys must be strings"))?;
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        t.insert(k, to_toml(&v, &key)?);
    }
    Ok(t)
}

/// The scenario `name` (built-in or a file) with `overrides` merged in.
fn load_scenario(name: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Scenario> {
    let base = Scenario::load(name).map_err(value_error)?;
    match overrides {
        Some(d) if !d.is_empty() => base
            .with_overrides(&to_table(d, "")?, &format!("{name} with overrides"))
            .map_err(value_error),
        _ => Ok(base),
    }
}

/// `num_envs` factory-inspection episodes stepped in Rust, NumPy in and out.
///
/// `BatchedEnv(scenario="3x8", num_envs=1, seed=0, threads=1,
/// autoreset=True, overrides=None, action="velocity", fault_claims=False,
/// nonfinite_actions="raise")`: `action` is how `step` reads actions (see
/// there); with `fault_claims`, the observations carry fault claims as the
/// trainer's default policies read them (fault slots a neighbour in view
/// is closer to come last, mask −1); `scenario` is a built-in name (`3x8`,
/// `5x12`, `8x20`, `16x40`) or a scenario file; `overrides` a dict shaped
/// like the scenario's TOML (`{"reward": {"w_delay": 1.0}}`). With
/// `autoreset`, an env whose episode ends starts its next one in the same
/// step (its observations are the new episode's; the finished one's
/// metrics are in `step`'s fifth value); without it, the env stays frozen
/// until `reset` or `reset_env`.
#[pyclass(module = "swarmpilot._core")]
struct BatchedEnv {
    env: VecEnv,
    seed: u64,
    state: Vec<f32>,
    /// The env being recorded for `frame`, its recorder and its label.
    recording: Option<(usize, FlightRecorder, String)>,
    action: ActionMode,
    nonfinite: NonFinite,
    threads: usize,
    autoreset: bool,
    fault_claims: bool,
    /// The actions of one step, as the simulator reads them.
    buf: Vec<f32>,
}

/// How `step` reads an agent's two action values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ActionMode {
    /// `u ∈ [−1, 1]²`, the velocity `u·v_max` (east, north), its norm
    /// clamped to 1 (`swarmpilot_sim::physics::velocity_fraction_action`).
    Velocity,
    /// The paper's `(σ¹ ∈ [−1, 1], σ² ∈ [0, 1])`: heading `(σ¹ + 1)·π`,
    /// speed `σ²·v_max`, clamped.
    Paper,
}

impl ActionMode {
    fn parse(s: &str) -> PyResult<Self> {
        match s {
            "velocity" => Ok(ActionMode::Velocity),
            "paper" => Ok(ActionMode::Paper),
            _ => Err(PyValueError::new_err(format!(
                "action={s:?}: the modes are \"velocity\" and \"paper\""
            ))),
        }
    }

    fn name(self) -> &'static str {
        match self {
            ActionMode::Velocity => "velocity",
            ActionMode::Paper => "paper",
        }
    }

    /// The bounds of one agent's action.
    fn bounds(self) -> ([f32; 2], [f32; 2]) {
        match self {
            ActionMode::Velocity => ([-1.0, -1.0], [1.0, 1.0]),
            ActionMode::Paper => ([-1.0, 0.0], [1.0, 1.0]),
        }
    }
}

/// What `step` does with a NaN or infinite action value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum NonFinite {
    /// `ValueError` (the default: a diverged policy is noticed).
    Raise,
    /// The agent hovers this step, with a `RuntimeWarning`.
    Hover,
}

impl NonFinite {
    fn parse(s: &str) -> PyResult<Self> {
        match s {
            "raise" => Ok(NonFinite::Raise),
            "hover" => Ok(NonFinite::Hover),
            _ => Err(PyValueError::new_err(format!(
                "nonfinite_actions={s:?}: the choices are \"raise\" and \"hover\""
            ))),
        }
    }

    fn name(self) -> &'static str {
        match self {
            NonFinite::Raise => "raise",
            NonFinite::Hover => "hover",
        }
    }
}

impl BatchedEnv {
    #[allow(clippy::too_many_arguments)]
    fn build(
        sc: &Scenario,
        num_envs: usize,
        seed: u64,
        threads: usize,
        autoreset: bool,
        action: &str,
        fault_claims: bool,
        nonfinite_actions: &str,
    ) -> PyResult<Self> {
        let action = ActionMode::parse(action)?;
        let nonfinite = NonFinite::parse(nonfinite_actions)?;
        let threads = threads.max(1);
        let mut env = VecEnv::new(sc, num_envs, threads).map_err(value_error)?;
        env.set_autoreset(autoreset);
        env.set_fault_claims(fault_claims);
        env.reset(seed);
        let state = vec![0.0; env.n_envs() * env.state_dim()];
        Ok(BatchedEnv {
            env,
            seed,
            state,
            recording: None,
            action,
            nonfinite,
            threads,
            autoreset,
            fault_claims,
            buf: Vec::new(),
        })
    }

    /// Checks the shape and the values of `step`'s actions and writes them
    /// into `self.buf` as the simulator's `(σ¹, σ²)`.
    fn take_actions(
        &mut self,
        py: Python<'_>,
        a: numpy::ndarray::ArrayViewD<'_, f32>,
    ) -> PyResult<()> {
        let (n, na) = (self.env.n_envs(), self.env.n_agents());
        let want = n * na * ACTION_DIM;
        let shaped = a.shape() == [n, na, ACTION_DIM];
        let flat = a.ndim() == 1 && a.len() == want;
        if !shaped && !flat {
            return Err(PyValueError::new_err(format!(
                "actions must be [num_envs, num_agents, {ACTION_DIM}] = [{n}, {na}, {ACTION_DIM}], \
                 or flat with {want} values; got shape {:?}",
                a.shape()
            )));
        }
        self.buf.clear();
        self.buf.extend(a.iter().copied());
        let mut hovered = 0usize;
        for (k, pair) in self.buf.chunks_exact_mut(ACTION_DIM).enumerate() {
            if pair.iter().all(|v| v.is_finite()) {
                if self.action == ActionMode::Velocity {
                    let a = swarmpilot_sim::physics::velocity_fraction_action([pair[0], pair[1]]);
                    pair.copy_from_slice(&a);
                }
                continue;
            }
            if self.nonfinite == NonFinite::Raise {
                return Err(PyValueError::new_err(format!(
                    "the action of env {}, agent {} is not finite: {:?} \
                     (nonfinite_actions=\"hover\" makes such an agent hover, with a warning)",
                    k / na,
                    k % na,
                    pair
                )));
            }
            pair.fill(0.0);
            hovered += 1;
        }
        if hovered > 0 {
            let msg = format!("{hovered} agents had a NaN or infinite action and hover this step");
            py.import("warnings")?.call_method1(
                "warn",
                (msg, py.get_type::<pyo3::exceptions::PyRuntimeWarning>()),
            )?;
        }
        Ok(())
    }

    fn check_env(&self, e: usize) -> PyResult<()> {
        if e >= self.env.n_envs() {
            return Err(PyIndexError::new_err(format!(
                "env {e} does not exist: the batch has {}",
                self.env.n_envs()
            )));
        }
        Ok(())
    }

    /// Starts the recorded env's flight afresh from its state now.
    fn restart_recording(&mut self) {
        let BatchedEnv { env, recording, .. } = self;
        if let Some((e, rec, label)) = recording {
            rec.episode = 0;
            rec.flight = None;
            let ev = TraceEvent::Start {
                episode: 0,
                view: env.view(*e),
                groups: Vec::new(),
            };
            rec.record(ev, label);
        }
    }

    /// Extends the recorded flight by the step just taken (or restarts it
    /// where auto-reset began the next episode).
    fn record_step(&mut self, finished: bool) {
        if finished
            && self
                .env
                .is_running(self.recording.as_ref().map_or(0, |r| r.0))
        {
            self.restart_recording();
            return;
        }
        let BatchedEnv { env, recording, .. } = self;
        if let Some((e, rec, label)) = recording {
            let ev = TraceEvent::Step {
                episode: 0,
                view: env.view(*e),
            };
            rec.record(ev, label);
        }
    }

    fn obs_array<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let (n, a) = (self.env.n_envs(), self.env.n_agents());
        let arr = Array3::from_shape_vec((n, a, OBS_DIM), self.env.observations().to_vec())
            .map_err(value_error)?;
        Ok(arr.into_pyarray(py))
    }
}

#[pymethods]
impl BatchedEnv {
    #[new]
    #[pyo3(signature = (scenario = "3x8", num_envs = 1, seed = 0, threads = 1, autoreset = true, overrides = None, action = "velocity", fault_claims = false, nonfinite_actions = "raise"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        scenario: &str,
        num_envs: usize,
        seed: u64,
        threads: usize,
        autoreset: bool,
        overrides: Option<&Bound<'_, PyDict>>,
        action: &str,
        fault_claims: bool,
        nonfinite_actions: &str,
    ) -> PyResult<Self> {
        let sc = load_scenario(scenario, overrides)?;
        Self::build(
            &sc,
            num_envs,
            seed,
            threads,
            autoreset,
            action,
            fault_claims,
            nonfinite_actions,
        )
    }

    /// Pickling (cloudpickle, `copy.deepcopy`, spawned processes): the env
    /// is rebuilt from its scenario (as TOML, so a scenario file need not
    /// exist where it is unpickled) and its constructor arguments, and
    /// reset with its last seed. The episodes in progress are not carried.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let f = py
            .import("swarmpilot._core")?
            .getattr("_batched_env_from_toml")?;
        let args = (
            self.env.scenario().to_toml(),
            self.env.n_envs(),
            self.seed,
            self.threads,
            self.autoreset,
            self.action.name(),
            self.fault_claims,
            self.nonfinite.name(),
        )
            .into_pyobject(py)?;
        PyTuple::new(py, [f.into_any(), args.into_any()])
    }

    /// How `step` reads actions: `"velocity"` or `"paper"`.
    #[getter]
    fn action_mode(&self) -> &'static str {
        self.action.name()
    }

    /// Lower bounds of one agent's action in this mode.
    #[getter]
    fn action_low(&self) -> [f32; 2] {
        self.action.bounds().0
    }

    /// Upper bounds of one agent's action in this mode.
    #[getter]
    fn action_high(&self) -> [f32; 2] {
        self.action.bounds().1
    }

    /// Whether the observations carry fault claims.
    #[getter]
    fn fault_claims(&self) -> bool {
        self.fault_claims
    }

    /// What `step` does with a NaN or infinite action: `"raise"` or
    /// `"hover"`.
    #[getter]
    fn nonfinite_actions(&self) -> &'static str {
        self.nonfinite.name()
    }

    /// Envs in the batch.
    #[getter]
    fn num_envs(&self) -> usize {
        self.env.n_envs()
    }

    /// UAVs (agents) per env.
    #[getter]
    fn num_agents(&self) -> usize {
        self.env.n_agents()
    }

    /// Faults per episode.
    #[getter]
    fn num_faults(&self) -> usize {
        self.env.scenario().n_faults
    }

    /// Values of one agent's observation (the runtime's layout).
    #[getter]
    fn obs_dim(&self) -> usize {
        OBS_DIM
    }

    /// Values of one agent's action: `(σ¹, σ²)`.
    #[getter]
    fn action_dim(&self) -> usize {
        ACTION_DIM
    }

    /// Values of one env's global state (the critic's input).
    #[getter]
    fn state_dim(&self) -> usize {
        self.env.state_dim()
    }

    /// The episode's time limit `T`, in steps.
    #[getter]
    fn max_steps(&self) -> u32 {
        self.env.scenario().world.episode_steps
    }

    /// Seconds per step `Δt`.
    #[getter]
    fn dt_s(&self) -> f32 {
        self.env.scenario().world.dt_s
    }

    /// The scenario's name.
    #[getter]
    fn scenario_name(&self) -> String {
        self.env.scenario().name.clone()
    }

    /// The seed of the last `reset` (or of the constructor).
    #[getter]
    fn seed(&self) -> u64 {
        self.seed
    }

    /// The scenario, overrides applied, as TOML text (a scenario file).
    fn scenario_toml(&self) -> PyResult<String> {
        toml::to_string(self.env.scenario()).map_err(value_error)
    }

    /// Starts a fresh episode in every env (env `e`: ChaCha8 seeded with
    /// `seed`, stream `e`; `None`: the last seed again) and returns the
    /// observations, `float32[num_envs, num_agents, obs_dim]`.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        if let Some(s) = seed {
            self.seed = s;
        }
        self.env.reset(self.seed);
        self.restart_recording();
        self.obs_array(py)
    }

    /// Starts env `e`'s next episode from its own stream, as auto-reset
    /// does (an episode in progress is abandoned).
    fn reset_env(&mut self, e: usize) -> PyResult<()> {
        self.env.reset_env(e).map_err(|err| match err {
            swarmpilot_sim::env::EnvError::EnvIndex { .. } => {
                PyIndexError::new_err(err.to_string())
            }
            other => value_error(other),
        })?;
        if self.recording.as_ref().is_some_and(|r| r.0 == e) {
            self.restart_recording();
        }
        Ok(())
    }

    /// Records env `e`'s flight from now on (until `record` names another
    /// env), for `frame`; `label` is the caption's policy name.
    #[pyo3(signature = (e = 0, label = "python"))]
    fn record(&mut self, e: usize, label: &str) -> PyResult<()> {
        self.check_env(e)?;
        self.recording = Some((
            e,
            FlightRecorder {
                episode: 0,
                flight: None,
            },
            label.to_string(),
        ));
        self.restart_recording();
        Ok(())
    }

    /// The recorded env's flight so far, drawn by the flight renderer (the
    /// picture `swarmpilot render` draws: paths, faults, zones, walls), as
    /// `uint8[height, width, 3]`.
    fn frame<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let flight = self
            .recording
            .as_ref()
            .and_then(|r| r.1.flight.as_ref())
            .ok_or_else(|| PyValueError::new_err("frame(): call record(e) first"))?;
        let img = render_rgb(std::slice::from_ref(flight)).map_err(value_error)?;
        let arr = Array3::from_shape_vec((img.height as usize, img.width as usize, 3), img.pixels)
            .map_err(value_error)?;
        Ok(arr.into_pyarray(py))
    }

    /// One step of every running env. `actions`: exactly `[num_envs,
    /// num_agents, 2]`, or flat with that many values (float32, or
    /// converted); per agent, in the `velocity` mode (default) `u ∈ [−1,
    /// 1]²`, the velocity `u·v_max` (east, north; `|u|` clamped to 1), in
    /// the `paper` mode `(σ¹ ∈ [−1, 1], σ² ∈ [0, 1])`, clamped. A NaN or
    /// infinite value raises `ValueError` (`nonfinite_actions="hover"`:
    /// that agent hovers, with a `RuntimeWarning`).
    ///
    /// Returns `(obs, rewards, terminated, truncated, finished)`: `obs`
    /// `float32[num_envs, num_agents, obs_dim]`; `rewards` the team reward
    /// (10) per env, `float32[num_envs]`; `terminated` (all faults
    /// inspected or all UAVs out of energy) and `truncated` (time limit),
    /// `bool[num_envs]`; `finished` a dict: `env` (`int64`, the envs whose
    /// episode ended in this step) and each episode metric (`float64`, in
    /// the same order).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let owned;
        let arr: PyReadonlyArrayDyn<'py, f32> = match actions.extract() {
            Ok(a) => a,
            Err(_) => {
                let np = py.import("numpy")?;
                let not_numeric = |_| {
                    PyTypeError::new_err(
                        "actions must be a numeric array of [num_envs, num_agents, 2] values",
                    )
                };
                owned = np
                    .call_method1("ascontiguousarray", (actions, "float32"))
                    .map_err(not_numeric)?;
                owned.extract().map_err(not_numeric)?
            }
        };
        let recorded = self.recording.as_ref().map(|r| r.0);
        self.take_actions(py, arr.as_array())?;
        let step = self.env.step(&self.buf).map_err(value_error)?;
        let (n, a) = (
            step.rewards.len(),
            step.obs.len() / (step.rewards.len() * OBS_DIM),
        );
        let obs = Array3::from_shape_vec((n, a, OBS_DIM), step.obs.to_vec())
            .map_err(value_error)?
            .into_pyarray(py);
        let rewards = PyArray1::from_slice(py, step.rewards);
        let terminated = PyArray1::from_slice(py, step.terminated);
        let truncated = PyArray1::from_slice(py, step.truncated);
        let finished = PyDict::new(py);
        let done: Vec<(usize, [f64; 8])> = step
            .finished
            .iter()
            .enumerate()
            .filter_map(|(e, m)| m.as_ref().map(|m| (e, metric_values(m))))
            .collect();
        let envs: Vec<i64> = done.iter().map(|(e, _)| *e as i64).collect();
        finished.set_item("env", PyArray1::from_vec(py, envs))?;
        for (i, name) in METRIC_NAMES.iter().enumerate() {
            let col: Vec<f64> = done.iter().map(|(_, v)| v[i]).collect();
            finished.set_item(*name, PyArray1::from_vec(py, col))?;
        }
        if let Some(e) = recorded {
            let ended = done.iter().any(|(d, _)| *d == e);
            self.record_step(ended);
        }
        PyTuple::new(
            py,
            [
                obs.into_any(),
                rewards.into_any(),
                terminated.into_any(),
                truncated.into_any(),
                finished.into_any(),
            ],
        )
    }

    /// The current observations, `float32[num_envs, num_agents, obs_dim]`.
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f32>>> {
        self.obs_array(py)
    }

    /// The global state of every env (the critic's input),
    /// `float32[num_envs, state_dim]`: per UAV `x`, `y`, `vx`, `vy`,
    /// remaining energy, active; per fault `x`, `y`, inspected; elapsed
    /// time; every value in `[−1, 1]`.
    fn state<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        self.env.global_state(&mut self.state);
        let arr = Array2::from_shape_vec(
            (self.env.n_envs(), self.env.state_dim()),
            self.state.clone(),
        )
        .map_err(value_error)?;
        Ok(arr.into_pyarray(py))
    }

    /// Whether env `e` is in an episode (always, with auto-reset).
    fn is_running(&self, e: usize) -> PyResult<bool> {
        self.check_env(e)?;
        Ok(self.env.is_running(e))
    }

    /// Env `e`'s world now as plain arrays (positions in metres): `t`
    /// (steps), `area_m`, `uav_pos` `[num_agents, 2]`, `uav_energy_frac`,
    /// `fault_pos` `[num_faults, 2]`, `fault_done`, `zones` and `walls`
    /// `[k, 4]` as `x0, y0, x1, y1`.
    fn snapshot<'py>(&self, py: Python<'py>, e: usize) -> PyResult<Bound<'py, PyDict>> {
        self.check_env(e)?;
        let v = self.env.view(e);
        let sc = self.env.scenario();
        let d = PyDict::new(py);
        let uavs: Vec<f32> = (0..sc.n_uavs).flat_map(|j| v.uav_pos(j)).collect();
        let faults: Vec<f32> = (0..sc.n_faults).flat_map(|i| v.fault_pos(i)).collect();
        let done: Vec<bool> = (0..sc.n_faults).map(|i| v.fault_done(i)).collect();
        let energy: Vec<f32> = (0..sc.n_uavs).map(|j| v.uav_energy_frac(j)).collect();
        d.set_item("t", v.t)?;
        d.set_item("area_m", sc.world.size_m)?;
        d.set_item(
            "uav_pos",
            PyArray1::from_vec(py, uavs).reshape([sc.n_uavs, 2])?,
        )?;
        d.set_item("uav_energy_frac", PyArray1::from_vec(py, energy))?;
        d.set_item(
            "fault_pos",
            PyArray1::from_vec(py, faults).reshape([sc.n_faults, 2])?,
        )?;
        d.set_item("fault_done", PyArray1::from_vec(py, done))?;
        let zones: Vec<f32> = sc
            .zones
            .iter()
            .flat_map(|z| [z.x0, z.y0, z.x1, z.y1])
            .collect();
        d.set_item(
            "zones",
            PyArray1::from_vec(py, zones).reshape([sc.zones.len(), 4])?,
        )?;
        let walls: Vec<f32> = sc
            .walls
            .iter()
            .flat_map(|w| [w.x0, w.y0, w.x1, w.y1])
            .collect();
        d.set_item(
            "walls",
            PyArray1::from_vec(py, walls).reshape([sc.walls.len(), 4])?,
        )?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "BatchedEnv(scenario={:?}, num_envs={}, num_agents={}, seed={})",
            self.env.scenario().name,
            self.env.n_envs(),
            self.env.n_agents(),
            self.seed
        )
    }
}

/// The built-in scenarios' names.
#[pyfunction]
fn scenarios() -> Vec<&'static str> {
    BUILTIN.iter().map(|(n, _)| *n).collect()
}

/// A scenario (built-in name or file, overrides merged) as TOML text.
#[pyfunction]
#[pyo3(signature = (scenario, overrides = None))]
fn scenario_toml(scenario: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<String> {
    toml::to_string(&load_scenario(scenario, overrides)?).map_err(value_error)
}

/// The runtime's velocity head (`swarmpilot_runtime::actor::velocity_action`):
/// each row `u = (u₀, u₁)` of `float32[..., 2]`, read as a velocity, becomes
/// the paper's action `(σ¹, σ²)`: heading `atan2(u₁, u₀)`, speed
/// `tanh |u|`. A policy with a Gaussian over `u` acts as the trainer's.
#[pyfunction]
fn velocity_action<'py>(
    py: Python<'py>,
    u: PyReadonlyArrayDyn<'py, f32>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let a = u.as_array();
    if a.ndim() == 0 || a.shape()[a.ndim() - 1] != ACTION_DIM {
        return Err(PyValueError::new_err(format!(
            "velocity_action: the last axis must hold {ACTION_DIM} values, got shape {:?}",
            a.shape()
        )));
    }
    let flat: Vec<f32> = a.iter().copied().collect();
    let out: Vec<f32> = flat
        .chunks_exact(ACTION_DIM)
        .flat_map(|c| velocity_head(&[c[0], c[1]]))
        .collect();
    let arr = numpy::ndarray::ArrayD::from_shape_vec(a.shape(), out).map_err(value_error)?;
    Ok(arr.into_pyarray(py))
}

/// Rebuilds a pickled [`BatchedEnv`] (its `__reduce__`).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn _batched_env_from_toml(
    scenario_toml: &str,
    num_envs: usize,
    seed: u64,
    threads: usize,
    autoreset: bool,
    action: &str,
    fault_claims: bool,
    nonfinite_actions: &str,
) -> PyResult<BatchedEnv> {
    let sc = Scenario::from_toml(scenario_toml, "a pickled BatchedEnv").map_err(value_error)?;
    BatchedEnv::build(
        &sc,
        num_envs,
        seed,
        threads,
        autoreset,
        action,
        fault_claims,
        nonfinite_actions,
    )
}

/// The extension module `swarmpilot._core`.
#[pymodule]
#[pyo3(name = "_core")]
fn core_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<BatchedEnv>()?;
    m.add_function(wrap_pyfunction!(scenarios, m)?)?;
    m.add_function(wrap_pyfunction!(scenario_toml, m)?)?;
    m.add_function(wrap_pyfunction!(velocity_action, m)?)?;
    m.add_function(wrap_pyfunction!(_batched_env_from_toml, m)?)?;
    m.add("OBS_DIM", OBS_DIM)?;
    m.add("ACTION_DIM", ACTION_DIM)?;
    m.add("ACTION_LOW", [-1.0f32, 0.0])?;
    m.add("ACTION_HIGH", [1.0f32, 1.0])?;
    m.add("METRICS", METRIC_NAMES.to_vec())?;
    Ok(())
}
