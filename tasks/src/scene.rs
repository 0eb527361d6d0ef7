//! A task's state as plane geometry, for pictures of episodes (`hippo eval --frames`): capsules and
//! discs in world metres, each with the part of the task it shows. The geometry is the simulation's own
//! (link lengths, finger openings, the payload's position), read at the moment [`crate::Task::scene`] is
//! called.

/// What a shape depicts; a renderer picks its colour from this.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    /// Links and the base of an arm, a cart and its pole.
    Body,
    /// The part that acts on the world: a fingertip, a gripper's palm and fingers.
    Effector,
    /// Where the agent must go, shown in the present observation.
    Goal,
    /// Where the agent must go, absent from the present observation (it has to be remembered).
    GoalUnseen,
    /// A thing the agent moves: the gripper's payload.
    Object,
}

/// One primitive: a capsule from `a` to `b` (a disc where `a == b`) of `radius`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    pub a: [f64; 2],
    pub b: [f64; 2],
    pub radius: f64,
    pub role: Role,
}

impl Shape {
    pub fn capsule(a: [f64; 2], b: [f64; 2], radius: f64, role: Role) -> Self {
        Shape { a, b, radius, role }
    }

    pub fn disc(c: [f64; 2], radius: f64, role: Role) -> Self {
        Shape { a: c, b: c, radius, role }
    }
}

/// A picture of the task at one moment: the square `[-extent, extent]^2` of the plane, `+y` up, and the
/// shapes in it, drawn in order (later ones on top).
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub extent: f64,
    pub shapes: Vec<Shape>,
}

/// The joints of a planar chain from the origin: `links[i]` long, each angle relative to the previous link.
pub(crate) fn chain(links: &[f64], angles: &[f64]) -> Vec<[f64; 2]> {
    let (mut p, mut phi) = ([0.0, 0.0], 0.0);
    let mut out = vec![p];
    for (l, q) in links.iter().zip(angles) {
        phi += q;
        p = [p[0] + l * phi.cos(), p[1] + l * phi.sin()];
        out.push(p);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chain_adds_its_links_angle_on_angle() {
        let pts = chain(&[1.0, 1.0], &[0.0, std::f64::consts::FRAC_PI_2]);
        assert_eq!(pts.len(), 3);
        assert!((pts[1][0] - 1.0).abs() < 1e-12 && pts[1][1].abs() < 1e-12);
        assert!((pts[2][0] - 1.0).abs() < 1e-12 && (pts[2][1] - 1.0).abs() < 1e-12);
    }
}
