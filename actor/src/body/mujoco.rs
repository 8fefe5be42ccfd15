//! What HalfCheetah and Ant share: loading a Gymnasium model once per process, Gymnasium's
//! reset noise, the frame-skipped step, and catching a diverged simulation.

use super::EnvError;
use mujoco_rs::mujoco_c::mjtWarning;
use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, Once};

/// Gymnasium's frame skip for both models: one env step is 5 physics steps (dt = 0.05 s).
pub const FRAME_SKIP: usize = 5;
/// Gymnasium's `reset_noise_scale` for both models.
pub const RESET_NOISE: f64 = 0.1;

/// Where the Gymnasium models live: `$GOALRL_ASSETS_DIR` at run time, else the `.deps/assets`
/// of the checkout this was built in (set in `.cargo/config.toml`).
pub fn assets_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("GOALRL_ASSETS_DIR") {
        return dir.into();
    }
    option_env!("GOALRL_ASSETS_DIR").unwrap_or(".deps/assets").into()
}

/// Models already compiled in this process: every env of an actor shares one read-only model.
static MODELS: Mutex<Option<HashMap<PathBuf, Arc<MjModel>>>> = Mutex::new(None);
static LOG_HOOK: Once = Once::new();

/// Makes a model variant from a model file's text, or says why it cannot.
pub type XmlEdit = fn(&str) -> Result<String, String>;

/// The model `key` names, compiled once per process: from the file at `path`, edited by
/// `edit` when one is given (a variant of a Gymnasium model; `key` then names the variant).
fn load_model(key: &Path, path: &Path, edit: Option<XmlEdit>) -> Result<Arc<MjModel>, EnvError> {
    // MuJoCo's messages go to `log` (and so to tracing) instead of stderr + MUJOCO_LOG.TXT in
    // the working directory. SAFETY: every use of MuJoCo in goalrl goes through this function
    // or `MujocoBody::from_xml`, so no other thread can be inside MuJoCo while the hook is
    // installed.
    LOG_HOOK.call_once(|| unsafe { install_logging_hook() });
    let mut cache = MODELS.lock().unwrap_or_else(|e| e.into_inner());
    let cache = cache.get_or_insert_with(HashMap::new);
    if let Some(model) = cache.get(key) {
        return Ok(model.clone());
    }
    let bad = |reason: String| EnvError::Model { path: path.into(), reason };
    if !path.is_file() {
        return Err(bad("no such file".into()));
    }
    let model = match edit {
        None => MjModel::from_xml(path).map_err(|e| bad(e.to_string()))?,
        Some(edit) => {
            let xml = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
            MjModel::from_xml_string(&edit(&xml).map_err(bad)?).map_err(|e| bad(e.to_string()))?
        }
    };
    let model = Arc::new(model);
    cache.insert(key.into(), model.clone());
    Ok(model)
}

/// One MuJoCo simulation with Gymnasium's MujocoEnv conventions.
pub struct MujocoBody {
    data: MjData<Arc<MjModel>>,
    init_qpos: Vec<f64>,
    dt: f64,
}

impl MujocoBody {
    /// Loads (or reuses) the model at `path` and makes a fresh simulation state for it.
    pub fn load(path: &Path) -> Result<Self, EnvError> {
        Self::load_edited(path, path, None)
    }

    /// Like [`MujocoBody::load`], for the model `edit` makes of the file's text; `key` names
    /// the edited model (models are shared per process by name).
    pub fn load_edited(key: &Path, path: &Path, edit: Option<XmlEdit>) -> Result<Self, EnvError> {
        let model = load_model(key, path, edit)?;
        let init_qpos = model.qpos0().to_vec();
        let dt = model.opt().timestep * FRAME_SKIP as f64;
        let data = MjData::try_new(model)
            .map_err(|e| EnvError::Model { path: path.into(), reason: e.to_string() })?;
        Ok(Self { data, init_qpos, dt })
    }

    /// A simulation of the model text `xml`, compiled for it alone (not shared), for benchmarks
    /// and tests that compare variants of a model; `name` says which in errors.
    pub fn from_xml(name: &Path, xml: &str) -> Result<Self, EnvError> {
        let bad = |reason: String| EnvError::Model { path: name.into(), reason };
        // As in load_model: MuJoCo's messages to tracing, not MUJOCO_LOG.TXT.
        LOG_HOOK.call_once(|| unsafe { install_logging_hook() });
        let model = Arc::new(MjModel::from_xml_string(xml).map_err(|e| bad(e.to_string()))?);
        let (init_qpos, dt) = (model.qpos0().to_vec(), model.opt().timestep * FRAME_SKIP as f64);
        let data = MjData::try_new(model).map_err(|e| bad(e.to_string()))?;
        Ok(Self { data, init_qpos, dt })
    }

    /// Refuses a model whose nq/nv/nu/nbody are not the `expected` of the body `name`.
    pub fn check_sizes(&self, path: &Path, name: &str, expected: [usize; 4]) -> Result<(), EnvError> {
        let d = &self.data;
        let found = [d.qpos().len(), d.qvel().len(), d.ctrl().len(), d.xpos().len()];
        if found == expected {
            return Ok(());
        }
        let join = |v: [usize; 4]| v.map(|n| n.to_string()).join("/");
        Err(EnvError::Model {
            path: path.into(),
            reason: format!("expected {name}'s nq/nv/nu/nbody = {}, found {}", join(expected), join(found)),
        })
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// Direct access for benchmarks that drive MuJoCo without the wrapper.
    pub fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }

    /// Gymnasium's reset: `mj_resetData`, then qpos = qpos0 + U(−0.1, 0.1) and
    /// qvel = 0.1·N(0, 1), then `mj_forward`; the noise only on the first `nq` qpos and `nv`
    /// qvel values (the rest stay at qpos0, at rest: HIRO's blocks). From `seed` alone.
    pub fn reset_with_noise(&mut self, seed: u64, nq: usize, nv: usize) {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        self.data.reset();
        for (q, q0) in self.data.qpos_mut().iter_mut().zip(&self.init_qpos).take(nq) {
            *q = q0 + rng.random_range(-RESET_NOISE..RESET_NOISE);
        }
        for v in self.data.qvel_mut().iter_mut().take(nv) {
            *v = RESET_NOISE * rng.sample::<f64, _>(StandardNormal);
        }
        self.data.forward();
    }

    /// Gymnasium's `set_state` after `mj_resetData`: for replaying recorded initial states.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), EnvError> {
        let (nq, nv) = (self.data.qpos().len(), self.data.qvel().len());
        if qpos.len() != nq || qvel.len() != nv {
            return Err(EnvError::Config(format!(
                "state has {} qpos and {} qvel values, the model has nq = {nq}, nv = {nv}",
                qpos.len(),
                qvel.len()
            )));
        }
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        Ok(())
    }

    /// Gymnasium's `do_simulation`: ctrl = action (MuJoCo clamps to ctrlrange), `FRAME_SKIP`
    /// physics steps, then `mj_rnePostConstraint` when the caller needs `cfrc_ext`.
    /// Returns `Some(what)` when MuJoCo found a diverged state (and reset it by itself).
    #[inline]
    pub fn simulate(&mut self, action: &[f32], contact_forces: bool) -> Option<String> {
        for (c, &a) in self.data.ctrl_mut().iter_mut().zip(action) {
            *c = a as f64;
        }
        for _ in 0..FRAME_SKIP {
            self.data.step();
        }
        if contact_forces {
            self.data.rne_post_constraint();
        }
        self.divergence()
    }

    fn divergence(&self) -> Option<String> {
        // The counters persist until mj_resetData, which `reset_with_noise` calls.
        let warnings = self.data.warning();
        [
            (mjtWarning::mjWARN_BADQPOS, "qpos"),
            (mjtWarning::mjWARN_BADQVEL, "qvel"),
            (mjtWarning::mjWARN_BADQACC, "qacc"),
        ]
        .into_iter()
        .find(|(w, _)| warnings[*w as usize].number > 0)
        .map(|(w, name)| {
            let dof = warnings[w as usize].lastinfo;
            format!("NaN, Inf or huge value in {name} at DOF {dof}; MuJoCo reset the state")
        })
    }
}
