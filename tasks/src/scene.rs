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

impl Role {
    /// The colour pictures of episodes give this part (`hippo eval --frames`, the Python package's
    /// `render()`), as 8-bit RGB.
    pub fn rgb(self) -> [u8; 3] {
        match self {
            Role::Body => [70; 3],
            Role::Effector => [31, 119, 180],
            Role::Goal => [214, 39, 40],
            Role::GoalUnseen => [245, 185, 185],
            Role::Object => [255, 127, 14],
        }
    }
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

impl Scene {
    /// The scene as a `size`×`size` RGB image (row-major, row 0 at the top, 3 bytes a pixel) on white:
    /// each shape anti-aliased by [`crate::raster::Canvas`] and laid over the ones before it in its
    /// role's colour.
    pub fn rgb(&self, size: usize) -> Vec<u8> {
        let mut image = vec![255.0f32; size * size * 3];
        let mut mask = vec![0.0f32; size * size];
        for shape in &self.shapes {
            let mut canvas = crate::raster::Canvas::new(&mut mask, size, self.extent);
            if shape.a == shape.b {
                canvas.disc(shape.a, shape.radius, 1.0);
            } else {
                canvas.segment(shape.a, shape.b, shape.radius, 1.0);
            }
            let colour = shape.role.rgb().map(f32::from);
            for (pixel, &m) in image.chunks_exact_mut(3).zip(&mask) {
                for (channel, c) in pixel.iter_mut().zip(colour) {
                    *channel += m * (c - *channel);
                }
            }
        }
        image.iter().map(|&v| v.round().clamp(0.0, 255.0) as u8).collect()
    }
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
    fn a_scene_is_drawn_in_its_roles_colours_on_white() {
        let scene = Scene { extent: 1.0, shapes: vec![Shape::disc([0.0, 0.0], 0.3, Role::Goal)] };
        let size = 16;
        let image = scene.rgb(size);
        assert_eq!(image.len(), size * size * 3);
        let pixel = |row: usize, col: usize| &image[(row * size + col) * 3..][..3];
        assert_eq!(pixel(0, 0), [255, 255, 255], "a corner stays white");
        assert_eq!(pixel(8, 8), Role::Goal.rgb(), "the disc's centre has the goal's colour");
    }

    #[test]
    fn a_chain_adds_its_links_angle_on_angle() {
        let pts = chain(&[1.0, 1.0], &[0.0, std::f64::consts::FRAC_PI_2]);
        assert_eq!(pts.len(), 3);
        assert!((pts[1][0] - 1.0).abs() < 1e-12 && pts[1][1].abs() < 1e-12);
        assert!((pts[2][0] - 1.0).abs() < 1e-12 && (pts[2][1] - 1.0).abs() < 1e-12);
    }
}
