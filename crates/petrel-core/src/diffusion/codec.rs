//! The two edges of the loop (DESIGN §1): the model works on normalised
//! sample vectors in the canonical frame of the step (`frame.rs`), guidance,
//! projection and selection on trajectories in the world. `Codec` converts
//! one into the other.

use super::frame::{Frame, Layout};
use super::model::DiffusionModel;
use crate::trajectory::Trajectory;

/// Converts between normalised local sample vectors and world trajectories.
pub struct Codec<'a> {
    model: &'a DiffusionModel,
    pub layout: Layout,
    frame: Frame,
    dt: f64,
}

impl<'a> Codec<'a> {
    pub fn new(model: &'a DiffusionModel, frame: Frame, dt: f64) -> Self {
        Codec {
            model,
            layout: model.layout(),
            frame,
            dt,
        }
    }

    /// The model's condition for `b` candidates: the goal in the frame, scaled.
    pub fn condition(&self, goal: &[f64], b: usize) -> Vec<f32> {
        let mut local_goal = vec![0.0; self.layout.cond_len()];
        self.frame.point_to_local(goal, &mut local_goal);
        let cond1: Vec<f32> = local_goal
            .iter()
            .map(|v| (v / self.model.manifest.normalizer.cond_scale) as f32)
            .collect();
        (0..b).flat_map(|_| cond1.iter().copied()).collect()
    }

    /// Every candidate of a batch of sample vectors, in the world.
    pub fn decode_batch(&self, x: &[f32]) -> Vec<Trajectory> {
        x.chunks(self.layout.len()).map(|xs| self.decode(xs)).collect()
    }

    /// Trajectories into a batch of sample vectors, in-painted or not.
    pub fn encode_batch(&self, ts: &[Trajectory], x: &mut [f32], inpaint: bool) {
        for (t, xs) in ts.iter().zip(x.chunks_mut(self.layout.len())) {
            self.encode(t, xs);
            if inpaint {
                self.inpaint(xs);
            }
        }
    }

    /// In-paints every candidate of a batch.
    pub fn inpaint_batch(&self, x: &mut [f32]) {
        for xs in x.chunks_mut(self.layout.len()) {
            self.inpaint(xs);
        }
    }

    /// A sample vector as a world trajectory.
    pub fn decode(&self, x: &[f32]) -> Trajectory {
        let l = self.layout;
        let mut v: Vec<f64> = x.iter().map(|&a| a as f64).collect();
        self.model.manifest.normalizer.denormalize(&mut v);
        let mut positions = vec![0.0; (l.horizon + 1) * l.dim];
        let mut controls = vec![0.0; l.horizon * l.dim];
        for k in 0..=l.horizon {
            self.frame
                .point_to_world(&v[l.position(k)], &mut positions[k * l.dim..(k + 1) * l.dim]);
        }
        for k in 0..l.horizon {
            self.frame
                .vec_to_world(&v[l.control(k)], &mut controls[k * l.dim..(k + 1) * l.dim]);
        }
        Trajectory {
            dim: l.dim,
            horizon: l.horizon,
            dt: self.dt,
            positions,
            controls,
        }
    }

    /// A world trajectory into a sample vector.
    pub fn encode(&self, t: &Trajectory, x: &mut [f32]) {
        let l = self.layout;
        let mut v = vec![0.0; l.len()];
        for k in 0..=l.horizon {
            self.frame.point_to_local(t.position(k), &mut v[l.position(k)]);
        }
        for k in 0..l.horizon {
            self.frame.vec_to_local(t.control(k), &mut v[l.control(k)]);
        }
        self.model.manifest.normalizer.normalize(&mut v);
        for (a, b) in x.iter_mut().zip(&v) {
            *a = *b as f32;
        }
    }

    /// In-paints the current position (the frame's origin).
    pub fn inpaint(&self, x: &mut [f32]) {
        let n = &self.model.manifest.normalizer;
        for j in self.layout.inpainted() {
            x[j] = ((0.0 - n.mean[j]) / n.std[j]) as f32;
        }
    }
}
