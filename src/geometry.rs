//! Poses on ALFRED's 0.25 m grid, discrete actions, angle wrapping and the
//! THOR camera model (contract §2).

/// Grid step in metres.
pub const GRID: f64 = 0.25;
/// Lowest allowed camera horizon (looking up), degrees.
pub const HORIZON_MIN: i32 = -30;
/// Highest allowed camera horizon (looking down), degrees.
pub const HORIZON_MAX: i32 = 60;

/// Grid coordinate of a metric coordinate: `round(x / 0.25)`.
pub fn to_grid(metres: f64) -> i32 {
    (metres / GRID).round() as i32
}

/// An agent pose on the grid. Replay does integer arithmetic only, so
/// positions never drift.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Pose {
    /// Grid x (east), `round(x / 0.25)`.
    pub gx: i32,
    /// Grid z (north), `round(z / 0.25)`.
    pub gz: i32,
    /// Heading in degrees, one of 0, 90, 180, 270 (0 faces +z, 90 faces +x).
    pub rotation: i32,
    /// Camera pitch in degrees, positive looks down, in [-30, 60].
    pub horizon: i32,
}

impl Pose {
    /// x in metres.
    pub fn x(&self) -> f64 {
        self.gx as f64 * GRID
    }

    /// z in metres.
    pub fn z(&self) -> f64 {
        self.gz as f64 * GRID
    }

    /// The heading as ALFRED's `dir` (rotation / 90).
    pub fn dir(&self) -> i32 {
        self.rotation / 90
    }

    /// The grid step of one `MoveAhead_25` along the current heading.
    pub fn forward_step(&self) -> (i32, i32) {
        match self.rotation {
            0 => (0, 1),
            90 => (1, 0),
            180 => (0, -1),
            _ => (-1, 0),
        }
    }
}

/// ALFRED's discrete low-level actions (`discrete_action.action`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Action {
    MoveAhead,
    RotateLeft,
    RotateRight,
    LookDown,
    LookUp,
    PickupObject,
    PutObject,
    OpenObject,
    CloseObject,
    ToggleObjectOn,
    ToggleObjectOff,
    SliceObject,
}

impl Action {
    /// Every action, in a fixed order.
    pub const ALL: [Action; 12] = [
        Action::MoveAhead,
        Action::RotateLeft,
        Action::RotateRight,
        Action::LookDown,
        Action::LookUp,
        Action::PickupObject,
        Action::PutObject,
        Action::OpenObject,
        Action::CloseObject,
        Action::ToggleObjectOn,
        Action::ToggleObjectOff,
        Action::SliceObject,
    ];

    /// ALFRED's name, as in `discrete_action.action`.
    pub fn name(self) -> &'static str {
        match self {
            Action::MoveAhead => "MoveAhead_25",
            Action::RotateLeft => "RotateLeft_90",
            Action::RotateRight => "RotateRight_90",
            Action::LookDown => "LookDown_15",
            Action::LookUp => "LookUp_15",
            Action::PickupObject => "PickupObject",
            Action::PutObject => "PutObject",
            Action::OpenObject => "OpenObject",
            Action::CloseObject => "CloseObject",
            Action::ToggleObjectOn => "ToggleObjectOn",
            Action::ToggleObjectOff => "ToggleObjectOff",
            Action::SliceObject => "SliceObject",
        }
    }

    /// Parses ALFRED's discrete action name.
    pub fn from_name(name: &str) -> Option<Action> {
        Action::ALL.into_iter().find(|a| a.name() == name)
    }

    /// True for the five pose-changing actions.
    pub fn is_navigation(self) -> bool {
        matches!(
            self,
            Action::MoveAhead
                | Action::RotateLeft
                | Action::RotateRight
                | Action::LookDown
                | Action::LookUp
        )
    }

    /// The pose after this action when it succeeds, or `None` when it fails
    /// by the project's rule (a look beyond [-30, 60]). Interaction actions
    /// leave the pose unchanged. Whether a move is blocked is the caller's
    /// business (expert replay never blocks; evaluation checks the grid).
    pub fn apply(self, pose: Pose) -> Option<Pose> {
        let mut next = pose;
        match self {
            Action::MoveAhead => {
                let (dx, dz) = pose.forward_step();
                next.gx += dx;
                next.gz += dz;
            }
            Action::RotateLeft => next.rotation = (pose.rotation + 270) % 360,
            Action::RotateRight => next.rotation = (pose.rotation + 90) % 360,
            Action::LookDown => next.horizon += 15,
            Action::LookUp => next.horizon -= 15,
            _ => {}
        }
        if next.horizon < HORIZON_MIN || next.horizon > HORIZON_MAX {
            return None;
        }
        Some(next)
    }
}

/// Wraps an angle in degrees into (-180, 180].
pub fn wrap_deg(a: f64) -> f64 {
    let mut w = a % 360.0;
    if w > 180.0 {
        w -= 360.0;
    } else if w <= -180.0 {
        w += 360.0;
    }
    w
}

/// Image size of THOR's camera in pixels (square).
pub const IMAGE_SIZE: f64 = 300.0;
/// Field of view in degrees, both ways.
pub const FOV_DEG: f64 = 60.0;
/// Camera height above the agent's `y` (measured; contract §2).
pub const CAMERA_Y_OFFSET: f64 = 0.675;
/// The agent's `y` above the floor (THOR's agent centre height), metres.
pub const AGENT_CENTRE_HEIGHT: f64 = 0.9;

/// Focal length in pixels, `150 / tan(30 deg)`.
pub fn focal_px() -> f64 {
    (IMAGE_SIZE / 2.0) / (FOV_DEG / 2.0).to_radians().tan()
}

/// Views per panorama (45 degrees apart).
pub const VIEWS: u8 = 8;

/// The camera of panorama view `view` (0..7, 45 degrees apart) at a pose.
pub fn view_camera(pose: &Pose, y_agent: f64, view: u8) -> Camera {
    let rot = (pose.rotation as f64 + 45.0 * view as f64) % 360.0;
    Camera::new(pose.x(), y_agent, pose.z(), rot, pose.horizon as f64)
}

/// A camera looking out of an agent pose (contract §2): position and
/// the right, up and forward unit vectors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Camera centre in world coordinates.
    pub pos: [f64; 3],
    /// Image-right direction.
    pub right: [f64; 3],
    /// Image-up direction.
    pub up: [f64; 3],
    /// Viewing direction.
    pub forward: [f64; 3],
    /// Focal length in pixels.
    pub f: f64,
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Camera {
    /// The camera of an agent at `(x, z)` with agent height `y_agent`,
    /// heading `rotation_deg` and horizon `horizon_deg`.
    pub fn new(x: f64, y_agent: f64, z: f64, rotation_deg: f64, horizon_deg: f64) -> Camera {
        let (sr, cr) = rotation_deg.to_radians().sin_cos();
        let (sh, ch) = horizon_deg.to_radians().sin_cos();
        Camera {
            pos: [x, y_agent + CAMERA_Y_OFFSET, z],
            right: [cr, 0.0, -sr],
            up: [sr * sh, ch, cr * sh],
            forward: [sr * ch, -sh, cr * ch],
            f: focal_px(),
        }
    }

    /// Camera-frame coordinates (right, up, forward) of a world point.
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let d = [p[0] - self.pos[0], p[1] - self.pos[1], p[2] - self.pos[2]];
        [dot(d, self.right), dot(d, self.up), dot(d, self.forward)]
    }

    /// Pixel coordinates (u right, v down, origin top-left) of a point in
    /// camera coordinates with positive depth.
    pub fn project_camera(&self, c: [f64; 3]) -> (f64, f64) {
        (
            IMAGE_SIZE / 2.0 + self.f * c[0] / c[2],
            IMAGE_SIZE / 2.0 - self.f * c[1] / c[2],
        )
    }

    /// The world point at pixel `(u, v)` and camera depth `depth` (the
    /// inverse of [`Camera::project_camera`]).
    pub fn unproject(&self, u: f64, v: f64, depth: f64) -> [f64; 3] {
        let x = (u - IMAGE_SIZE / 2.0) * depth / self.f;
        let y = (IMAGE_SIZE / 2.0 - v) * depth / self.f;
        let mut p = self.pos;
        for (i, p) in p.iter_mut().enumerate() {
            *p += self.right[i] * x + self.up[i] * y + self.forward[i] * depth;
        }
        p
    }

    /// Pixel coordinates of a world point, `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64)> {
        let c = self.to_camera(p);
        (c[2] > 1e-9).then(|| self.project_camera(c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_follows_the_spec_camera() {
        // Agent at the origin, y 0.9, facing +z, level: a point 2 m ahead at
        // camera height lands in the image centre.
        let cam = Camera::new(0.0, 0.9, 0.0, 0.0, 0.0);
        let (u, v) = cam.project([0.0, 1.575, 2.0]).unwrap();
        assert!((u - 150.0).abs() < 1e-9 && (v - 150.0).abs() < 1e-9);
        // 1 m to the right (+x when facing +z) at 2 m: u = 150 + f / 2.
        let (u, _) = cam.project([1.0, 1.575, 2.0]).unwrap();
        assert!((u - (150.0 + focal_px() / 2.0)).abs() < 1e-9);
        // Facing east (90): +x is ahead, +z is to the left.
        let east = Camera::new(0.0, 0.9, 0.0, 90.0, 0.0);
        let (u, _) = east.project([2.0, 1.575, 1.0]).unwrap();
        assert!(u < 150.0);
        // Looking down 30 degrees, a point below the camera along the view ray is centred.
        let down = Camera::new(0.0, 0.9, 0.0, 0.0, 30.0);
        let p = [
            0.0,
            1.575 - 30f64.to_radians().sin(),
            30f64.to_radians().cos(),
        ];
        let (u, v) = down.project(p).unwrap();
        assert!((u - 150.0).abs() < 1e-9 && (v - 150.0).abs() < 1e-9);
        assert_eq!(cam.project([0.0, 1.575, -1.0]), None);
    }

    #[test]
    fn wrap_is_half_open() {
        assert_eq!(wrap_deg(180.0), 180.0);
        assert_eq!(wrap_deg(-180.0), 180.0);
        assert_eq!(wrap_deg(540.0), 180.0);
        assert_eq!(wrap_deg(-90.0), -90.0);
        assert_eq!(wrap_deg(270.0), -90.0);
        assert_eq!(wrap_deg(-270.0), 90.0);
        assert_eq!(wrap_deg(0.0), 0.0);
        assert!((wrap_deg(359.5) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn actions_move_on_the_grid() {
        let p = Pose {
            gx: 0,
            gz: 0,
            rotation: 0,
            horizon: 30,
        };
        let m = Action::MoveAhead.apply(p).unwrap();
        assert_eq!((m.gx, m.gz), (0, 1));
        let r = Action::RotateRight.apply(p).unwrap();
        assert_eq!(r.rotation, 90);
        assert_eq!((Action::MoveAhead.apply(r).unwrap().gx), 1);
        let l = Action::RotateLeft.apply(p).unwrap();
        assert_eq!(l.rotation, 270);
        assert_eq!(Action::MoveAhead.apply(l).unwrap().gx, -1);
        let b = Action::RotateRight.apply(r).unwrap();
        assert_eq!(Action::MoveAhead.apply(b).unwrap().gz, -1);
        // 30 + 15 + 15 = 60 is allowed, one more look down fails.
        let d = Action::LookDown
            .apply(Action::LookDown.apply(p).unwrap())
            .unwrap();
        assert_eq!(d.horizon, 60);
        assert_eq!(Action::LookDown.apply(d), None);
        assert_eq!(Action::PickupObject.apply(p), Some(p));
    }

    #[test]
    fn names_round_trip() {
        for a in Action::ALL {
            assert_eq!(Action::from_name(a.name()), Some(a));
        }
        assert_eq!(Action::from_name("MoveAhead"), None);
        assert!((focal_px() - 259.8076211353316).abs() < 1e-9);
    }
}
