//! A MuJoCo model of a phic tree, stepped with held joint torques, with the
//! work of every force on the robot accounted per MuJoCo step.
//!
//! # Work accounting
//!
//! With MuJoCo's semi-implicit integration (`implicitfast`: `v⁺ = v + dt q̈(q,
//! v)`, then `q⁺ = q + dt v⁺`; with zero damping and no actuators it is the
//! semi-implicit Euler method) every force `f` that MuJoCo holds over a step
//! does, on the discrete motion, the work
//!
//! ```text
//! ΔW = fᵀ (q⁺ − q)        (J)
//! ```
//!
//! so the work of the held motor torque `τ` (the controller's output over its
//! period) is exact, and that of the environment,
//! `τ_ext = qfrc_constraint + J_c(q)ᵀ F` (contact and friction forces, and a
//! Cartesian force `F` applied at a body's centre of mass through
//! `xfrc_applied`, `J_c` the Jacobian of that point), is the discrete version
//! of `∫ q̇ᵀ τ_ext dt = ∫ F_extᵀ v dt`. The robot's mechanical energy
//! `H = ½ q̇ᵀ M q̇ + U_g` then satisfies `ΔH = W_motor + W_env` up to the
//! integrator's error, which shrinks with `dt` ([`Engine::mechanical_energy`]).

use anyhow::{anyhow, bail, Context, Result};
use mujoco_rs::prelude::*;
use nalgebra::{SMatrix, SVector};

/// Work done on the robot during one or more MuJoCo steps (J).
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct Work {
    /// By the motor torque (the controller's held `τ`, gravity compensation included).
    pub motor: f64,
    /// By contact (normal and friction) forces.
    pub contact: f64,
    /// By applied Cartesian forces (`xfrc_applied`).
    pub applied: f64,
}

impl Work {
    /// The environment's work `contact + applied` (J).
    pub fn env(&self) -> f64 {
        self.contact + self.applied
    }

    fn add(&mut self, o: &Work) {
        self.motor += o.motor;
        self.contact += o.contact;
        self.applied += o.applied;
    }
}

/// What [`Engine::step`] reports of the steps of one control period.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Period<const N: usize> {
    /// The work done on the robot (J).
    pub work: Work,
    /// The environment's joint torque `τ_ext = qfrc_constraint + J_cᵀ F`
    /// averaged over the steps (N·m, N; tree order): what a joint torque
    /// sensor, or an observer, would tell the controller of the period
    /// (`Controller::step_with_external`).
    pub external_torque: SVector<f64, N>,
}

/// A MuJoCo model with `N` hinge or slide joints in the order of a phic tree.
pub struct Engine<const N: usize> {
    data: MjData<Box<MjModel>>,
    qpos: [usize; N],
    dofs: [usize; N],
    /// Cartesian force (N) at the centre of mass of a body (MuJoCo body id).
    applied: Option<(usize, [f64; 3])>,
}

impl<const N: usize> Engine<N> {
    /// Loads `xml` (MJCF) and finds the joints `<name>_joint` of `bodies`
    /// (phic's body names, in tree order).
    pub fn new(xml: &str, bodies: [&str; N]) -> Result<Self> {
        let model = MjModel::from_xml_string(xml).map_err(|e| anyhow!("MuJoCo: {e}"))?;
        let nv = usize::try_from(model.ffi().nv).unwrap_or(0);
        if nv != N {
            bail!("MuJoCo model has {nv} degrees of freedom, the tree {N}");
        }
        let mut qpos = [0; N];
        let mut dofs = [0; N];
        for (i, b) in bodies.iter().enumerate() {
            let name = format!("{b}_joint");
            let j = model
                .name_to_id(MjtObjBase::mjOBJ_JOINT, &name)
                .ok_or_else(|| anyhow!("MuJoCo model has no joint `{name}`"))?;
            qpos[i] = usize::try_from(model.jnt_qposadr()[j])?;
            dofs[i] = usize::try_from(model.jnt_dofadr()[j])?;
        }
        let data = MjData::try_new(Box::new(model)).map_err(|e| anyhow!("MuJoCo data: {e}"))?;
        Ok(Self {
            data,
            qpos,
            dofs,
            applied: None,
        })
    }

    /// The MuJoCo time step (s).
    pub fn timestep(&self) -> f64 {
        self.data.model_opt().timestep
    }

    /// MuJoCo's id of body `name`.
    pub fn body_id(&self, name: &str) -> Result<usize> {
        self.data
            .model()
            .name_to_id(MjtObjBase::mjOBJ_BODY, name)
            .ok_or_else(|| anyhow!("MuJoCo model has no body `{name}`"))
    }

    /// Sets `(q, q̇)` (tree order) and recomputes every derived quantity
    /// (`mj_forward`).
    pub fn set_state(&mut self, q: &SVector<f64, N>, qd: &SVector<f64, N>) {
        for i in 0..N {
            self.data.qpos_mut()[self.qpos[i]] = q[i];
            self.data.qvel_mut()[self.dofs[i]] = qd[i];
        }
        self.data.forward();
    }

    /// Recomputes every derived quantity at the current state (`mj_forward`).
    pub fn forward(&mut self) {
        self.data.forward();
    }

    /// Joint positions, tree order.
    pub fn q(&self) -> SVector<f64, N> {
        SVector::from_fn(|i, _| self.data.qpos()[self.qpos[i]])
    }

    /// Joint velocities, tree order.
    pub fn qd(&self) -> SVector<f64, N> {
        SVector::from_fn(|i, _| self.data.qvel()[self.dofs[i]])
    }

    /// MuJoCo's joint-space mass matrix (`mj_fullM`), tree order.
    pub fn mass_matrix(&self) -> Result<SMatrix<f64, N, N>> {
        let mut full = vec![0.0; N * N];
        self.data
            .full_m(&mut full)
            .map_err(|e| anyhow!("mj_fullM: {e}"))?;
        Ok(SMatrix::from_fn(|r, c| {
            full[self.dofs[r] * N + self.dofs[c]]
        }))
    }

    /// MuJoCo's bias force `qfrc_bias = C(q, q̇) q̇ + g(q)` (N·m, N), tree order.
    pub fn bias(&self) -> SVector<f64, N> {
        SVector::from_fn(|i, _| self.data.qfrc_bias()[self.dofs[i]])
    }

    /// Mechanical energy `(U_g, T)` of the current state (J), as MuJoCo
    /// computes it in `mj_forward` (`<flag energy="enable"/>`).
    pub fn mechanical_energy(&self) -> (f64, f64) {
        let e = self.data.energy();
        (e[0], e[1])
    }

    /// Applies the Cartesian force `force` (N, world axes) at the centre of
    /// mass of MuJoCo body `body`, or none.
    pub fn set_applied(&mut self, applied: Option<(usize, [f64; 3])>) {
        self.applied = applied;
    }

    /// Moves mocap body `body` (MuJoCo body id) to `pos` (m).
    pub fn set_mocap(&mut self, body: usize, pos: [f64; 3]) -> Result<()> {
        let id = self
            .data
            .model()
            .body_mocapid()
            .get(body)
            .copied()
            .ok_or_else(|| anyhow!("no body {body}"))?;
        let id = usize::try_from(id).context("not a mocap body")?;
        self.data.mocap_pos_mut()[id] = pos;
        Ok(())
    }

    /// Contacts at the current state (after [`Engine::forward`] or a step):
    /// the sum of the normal forces (N) and the number of contacts.
    pub fn contact_normal_force(&self) -> (f64, usize) {
        let n = usize::try_from(self.data.ncon()).unwrap_or(0);
        let f = (0..n).map(|i| self.data.contact_force(i)[0]).sum();
        (f, n)
    }

    /// How often MuJoCo found a bad `qpos`, `qvel` or `qacc` (it then resets
    /// the state to the model's `qpos0` and goes on: a run with such a
    /// warning is no longer the closed loop).
    pub fn bad_state_warnings(&self) -> i32 {
        let w = self.data.warning();
        [
            MjtWarning::mjWARN_BADQPOS,
            MjtWarning::mjWARN_BADQVEL,
            MjtWarning::mjWARN_BADQACC,
        ]
        .iter()
        .filter_map(|k| w.get(*k as usize))
        .map(|s| s.number)
        .sum()
    }

    /// `substeps` MuJoCo steps with the joint torque `tau` (tree order) held,
    /// the applied force of [`Engine::set_applied`]; returns the work done
    /// on the robot (see the module docs) and the environment's mean joint
    /// torque over the steps. Errors if MuJoCo reset an unstable state
    /// ([`Engine::bad_state_warnings`]).
    pub fn step(&mut self, tau: &SVector<f64, N>, substeps: usize) -> Result<Period<N>> {
        let mut total = Work::default();
        let mut external = SVector::<f64, N>::zeros();
        for _ in 0..substeps {
            for i in 0..N {
                self.data.qfrc_applied_mut()[self.dofs[i]] = tau[i];
            }
            for f in self.data.xfrc_applied_mut().iter_mut() {
                *f = [0.0; 6];
            }
            if let Some((b, force)) = self.applied {
                if let Some(slot) = self.data.xfrc_applied_mut().get_mut(b) {
                    *slot = [force[0], force[1], force[2], 0.0, 0.0, 0.0];
                }
            }
            let q0 = self.q();
            self.data.step();
            // After mj_step the kinematics, qfrc_constraint and the Jacobians
            // still belong to the state the step started from.
            let dq = self.q() - q0;
            let constraint =
                SVector::<f64, N>::from_fn(|i, _| self.data.qfrc_constraint()[self.dofs[i]]);
            let pushed = match self.applied {
                Some((b, force)) => {
                    let (jacp, _) = self.data.jac_body_com(true, false, b);
                    SVector::<f64, N>::from_fn(|i, _| {
                        (0..3).map(|r| jacp[r * N + self.dofs[i]] * force[r]).sum()
                    })
                }
                None => SVector::zeros(),
            };
            external += constraint + pushed;
            total.add(&Work {
                motor: tau.dot(&dq),
                contact: constraint.dot(&dq),
                applied: pushed.dot(&dq),
            });
        }
        let bad = self.bad_state_warnings();
        if bad > 0 {
            bail!(
                "MuJoCo found an unstable state ({bad} bad qpos/qvel/qacc warnings) and reset it"
            );
        }
        Ok(Period {
            work: total,
            external_torque: external / substeps.max(1) as f64,
        })
    }
}
