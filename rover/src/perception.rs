//! The rover's eyes: its world model around it, fed by mast captures, and the look
//! cycle that answers the executor's question "may I drive on along this stretch?".
//!
//! Plain code (no network, no async runtime): [`crate::run`] moves the [`WorldModel`]
//! onto a blocking thread for each capture and feeds it the images the mast sent. The
//! science is `vap_mapping` (`local`: the capture's points, the fused [`LocalMap`], the
//! hazard map, the stretch check; `detour`: a way round on it; `mast`: the calibrated
//! cameras); this module only chooses the views and puts the answers together.
//!
//! # A look ([`LookCycle`])
//!
//! The executor stops and asks to look along a [`Stretch`] (the rover's position, then
//! the path ahead, a few metres of it). The cycle:
//!
//! 1. **First views**, chosen on what the model already knows: one far view (tilt
//!    [`EyesParams::far_tilt_deg`]) panned towards the stretch's point
//!    [`EyesParams::aim_m`] ahead; and a near view (tilt [`EyesParams::near_tilt_deg`],
//!    same pan) when the stretch's first [`EyesParams::near_m`] is not all known yet.
//! 2. Each capture is fused into the model ([`WorldModel::capture`], then
//!    [`WorldModel::add`]): its points from the
//!    pose estimate of the capture, shifted vertically by the median difference with
//!    the posts the model already knew (the dead-reckoned height drifts; the ground
//!    does not), then added post by post. **Visual odometry** on the look's first
//!    capture, before it is added ([`WorldModel::odometry`]): its map registered on the
//!    fused map of the looks before, which was placed from the estimate at the last
//!    stop (the estimator's anchor), measures where the rover stands in that map's
//!    frame, so the slip of the leg since; the capture's points are laid where the
//!    registration puts them, the estimate takes the measurement (which also moves the
//!    estimate at the last stop, through the wheels' scale it teaches: the map and the
//!    capture move by that much)
//!    ([`crate::localisation::Localiser::relative_fix`]) and the look goes on from it
//!    ([`Seen::odometry`]). When the far view's odometry is refused (sparse ground, too
//!    little of it on the map), the look takes its near view next and tries that one,
//!    the far view's points held out of the map meanwhile; accepted, both are laid
//!    where it puts them.
//! 3. **The fix** ([`WorldModel::localise`]), once the first views are fused, when the
//!    program brought the corridor's orbital map: the fused map registered on it
//!    (`vap_mapping::register`), searched within three sigmas of the estimate; a fix
//!    the estimate's gate accepts is taken by the look's copy of the estimate, the map
//!    moves by what the estimate moved ([`WorldModel::translate`]: it stays placed from
//!    the estimate) and the look goes on from it; the answer carries it ([`Seen::fix`])
//!    for the estimator, which takes the odometry and the fix in the same order.
//! 4. **Close views of the turns** ([`WorldModel::turn_views`]): a turn in place (the
//!    first from the rover's heading, where it stands) sweeps the belly pan's corners
//!    over ground out to 0.94 m from the rover, beside and behind it, which the views
//!    ahead rarely saw. When more than [`EyesParams::max_unknown_sweep`] of a turn's
//!    sweep is unknown on the fine map, up to [`EyesParams::max_turn_views`] close views
//!    (tilts of [`CLOSE_TILT_DEG`], matched over [`CLOSE_DEPTH_M`]) are aimed at the
//!    unknown cells, most cells first, and fused before the check; the same is done once
//!    for the turns of a detour before it is answered. What they still do not see does
//!    not block a turn (the rover cannot see under itself).
//! 5. **The check** ([`WorldModel::see`]): the hazard map of the fused model and the
//!    stretch against it (`check_stretch_with_belly`, the route's pitch and roll limits;
//!    where the footprint disc says hazard by a bump, a step or roughness, the belly pan
//!    along the heading on the fine map decides when [`EyesParams::min_known_for_belly`]
//!    of it is known). Leading unknown samples within [`EyesParams::standing_m`] of the
//!    rover are skipped (the ground under and just ahead of it, which the mast cannot
//!    see); any other unknown sample blocks. The turns in place along the stretch, the
//!    first from the rover's heading, are checked for the ground the pan's corners sweep
//!    (`check_turns`); the nearer of the two blockages is the answer's. When blocked
//!    within the lookahead and the side views were not taken yet, two more far views
//!    panned [`EyesParams::side_pan_deg`] either side are captured and fused, and the
//!    check is made again; then, still blocked, a detour is planned on the map
//!    (`plan_detour`), and dropped when its own turns would sweep a rock.
//!
//! # The worksite ([`WorksiteCycle`])
//!
//! A `model_worksite` task: the rover stands still and captures a panorama, `views`
//! views at tilt [`WORKSITE_TILT_DEG`] evenly round the mast
//! (`vap_mapping::worksite::panorama_pans_deg`), each fused with its grey levels into a
//! `vap_mapping::worksite::Worksite` centred on the rover; its DEM, ortho-image and the
//! views become the product's files ([`Modelled`]), which a later `transmit` sends.
//!
//! The answer, a [`Sight`], says how far the stretch is clear, what blocks it, the
//! detour if there is one, and what the look cost. A capture that does not come back,
//! an image of the wrong size, a pose that is not finite: the look fails with the
//! reason and the executor stops the rover in its safe mode (it never drives on blind).

use vap_clock::Stopwatch;
use vap_mapping::detour::{Detour, DetourParams, plan_detour};
use vap_mapping::layers::{Traversability, TraversabilityParams};
use vap_mapping::local::{
    BellyCheck, Blockage, BlockedBy, HazardMap, LocalError, LocalMap, PerceptionParams, capture_points,
    capture_samples, check_stretch_with_belly, check_turns, hazard_map_known, sweep_of_turn, turns_in_place,
    world_from_rover,
};
use vap_mapping::mast::MastCameras;
use vap_mapping::register::{RegisterParams, Registration, register};
use vap_mapping::routes::RouteParams;
use vap_mapping::worksite::{ProductFile, Worksite, panorama_pans_deg};
use vap_protocol::Pose2;
use vap_protocol::hardware::Pose3;
use vap_vision::GrayImage;

use crate::localisation::{AbsoluteFix, Localiser};

/// The smallest half side of a fix's search, metres.
pub const MIN_SEARCH_M: f64 = 1.0;
/// The largest, metres (a wider search costs time and finds rivals).
pub const MAX_SEARCH_M: f64 = 5.0;
/// The coarse grid of a search has at most about this many steps either side (a wider
/// window takes a coarser grid: the fine grid spans one coarse step either side).
pub const SEARCH_STEPS: f64 = 16.0;
/// The largest heading search either side, degrees.
pub const MAX_YAW_SEARCH_DEG: f64 = 2.0;
/// The orbital map's systematic error, one sigma per axis, metres: added to every fix's
/// covariance. The registration's own covariance holds only the noise: with the
/// visual odometry holding the estimate within a few decimetres, fixes taken at their
/// own covariance moved it 0.5 to 1 m off the truth (docs/localisation.md, 25 Dec 2026),
/// as the fixes' bias of 0.5 to 1 m along the heading seen since 22 Dec.
pub const ORBITAL_FIX_FLOOR_M: f64 = 0.5;
/// The orbital fix's heading floor, one sigma, degrees: added to its heading variance.
/// The registration's own variance let six fixes in a row turn the heading by 0.09-0.30
/// degrees each, alternately (noise), which took a heading the gyro held within 0.33
/// degrees of the truth to 0.85 (docs/localisation.md, 25 Dec 2026, afternoon).
pub const ORBITAL_FIX_YAW_FLOOR_DEG: f64 = 0.5;

/// The smallest half side of the visual odometry's search, metres (at 0.2 m, 8 of 45
/// refusals in a campaign's first two missions were at the search's edge).
pub const ODOMETRY_MIN_SEARCH_M: f64 = 0.4;
/// The largest, metres (beyond, the leg's dead reckoning is not trusted to seed it).
pub const ODOMETRY_MAX_SEARCH_M: f64 = 1.2;
/// The fused map is coarsened by this factor for the visual odometry (0.15 m posts).
pub const ODOMETRY_COARSENING: usize = 3;
/// Gaps of the coarsened map this many posts from a known one are filled for the visual odometry.
pub const ODOMETRY_FILL_POSTS: usize = 2;
/// The visual odometry's heading sigma, radians: it measures the translation only, and
/// this variance makes its heading carry nothing. Registered over one capture's
/// 30-degree wedge the heading came out 0.1-0.35 degrees off (the test
/// `visual_odometry_measures_a_legs_slip_on_the_map_of_the_look_before`), more than the
/// gyro drifts over a leg (0.03 degrees per root metre).
pub const ODOMETRY_YAW_SIGMA_RAD: f64 = 0.1745;

/// How a capture is registered on the fused map (the visual odometry): the fine map's
/// 5 cm posts hold the rocks and the small relief the orbital map cannot, so the
/// samples are 0.15 m blocks on the fused map coarsened to 0.15 m posts
/// ([`ODOMETRY_COARSENING`], its small gaps filled), the residuals' Huber scale and the
/// curvature's step are centimetres, and a fix is refused above 0.05 m of sigma. A block
/// counts when 30 % of its posts are known and 120 blocks are enough (a far view of sparse
/// ground holds 150-700, of which a turn leaves few on the map: at 50 % and 300, a quarter
/// of a campaign's stops had no odometry, most for too few samples). The
/// translation only: the heading is the gyro's ([`ODOMETRY_YAW_SIGMA_RAD`]). The search
/// window is set per look from the motion's uncertainty since the last stop.
pub fn odometry_register_params() -> RegisterParams {
    RegisterParams {
        sample_m: 0.15,
        min_block_known: 0.3,
        search_m: 0.5,
        coarse_step_m: 0.05,
        fine_step_m: 0.01,
        yaw_search_deg: 0.0,
        yaw_step_deg: 0.25,
        huber_m: 0.05,
        min_samples: 120,
        min_overlap: 0.2,
        ambiguity_radius_m: 0.25,
        min_distinctness: 0.25,
        max_sigma_m: 0.05,
        error_correlation_m: 0.3,
        curvature_step_m: 0.1,
        curvature_step_deg: 0.5,
    }
}

/// What the rover's hazard map takes off its clearance, metres: a rock measured a few
/// centimetres below the clearance may stand above it (the map's errors, a hidden side,
/// the 0.15 m hazard grid's means over 3 x 3 posts, which round a rock's top off).
pub const CLEARANCE_MARGIN_M: f64 = 0.08;

/// Errors of the rover's perception.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    /// A capture's image does not match the camera it claims to come from.
    #[error(
        "camera {camera} image is {width}x{height} px ({bytes} bytes), the mast's cameras are {expected_w}x{expected_h}"
    )]
    ImageSize {
        /// Camera 1, 2 or 3.
        camera: u8,
        /// Width it claims.
        width: u32,
        /// Height it claims.
        height: u32,
        /// Bytes it carries.
        bytes: usize,
        /// The camera's width.
        expected_w: u32,
        /// The camera's height.
        expected_h: u32,
    },
    /// The pose estimate cannot place the points.
    #[error("the pose estimate {0:?} is not finite")]
    BadPose(Pose3),
    /// The mapping library refused.
    #[error(transparent)]
    Local(#[from] LocalError),
}

/// How the rover looks.
#[derive(Debug, Clone, PartialEq)]
pub struct EyesParams {
    /// Tilt of the far view, degrees down (sees about 2 to 10 m ahead).
    pub far_tilt_deg: f64,
    /// Tilt of the near view, degrees down (about 1 to 3.4 m ahead).
    pub near_tilt_deg: f64,
    /// The far and near views are panned towards the stretch's point this far ahead, metres.
    pub aim_m: f64,
    /// A near view is taken when the stretch's first this-many metres are not all known.
    pub near_m: f64,
    /// Pan of the side views either side of the aim, degrees.
    pub side_pan_deg: f64,
    /// Unknown samples this close to the rover at the stretch's start are skipped, metres:
    /// a post is free only when the rover's whole footprint centred there is known, and
    /// for the posts within a footprint radius plus the mast's nearest range (about
    /// 0.8 + 1.0 m) that footprint overlaps the ground under the rover, which the mast
    /// cannot see and on which the rover stands. A hazard there still blocks.
    pub standing_m: f64,
    /// The fewest known posts shared with the model for a vertical registration.
    pub min_overlap_posts: usize,
    /// A footprint of which at least this fraction is known is a hazard when its known
    /// posts break a limit (`vap_mapping::local::hazard_map_known`; the map's default is
    /// 0.5): what the rover saw of a rock at the edge of what it saw still stops it.
    pub min_known_for_hazard: f64,
    /// Where the footprint disc says hazard by a bump, a step or roughness, the belly pan
    /// along the heading decides when at least this fraction of it is known on the fine
    /// map (`vap_mapping::local::check_stretch_with_belly`).
    pub min_known_for_belly: f64,
    /// A turn in place whose sweep the fine map knows less of than this fraction is
    /// looked at with close views before the check (`vap_mapping::local::sweep_of_turn`).
    pub max_unknown_sweep: f64,
    /// The most close views a look takes for its turns.
    pub max_turn_views: usize,
    /// The fewest unknown swept cells (5 cm) worth a close view.
    pub min_cells_per_turn_view: usize,
}

impl Default for EyesParams {
    fn default() -> Self {
        EyesParams {
            far_tilt_deg: 20.0,
            near_tilt_deg: 38.0,
            aim_m: 4.0,
            near_m: 3.0,
            side_pan_deg: 24.0,
            standing_m: 2.0,
            min_overlap_posts: 200,
            min_known_for_hazard: 0.2,
            min_known_for_belly: 0.8,
            max_unknown_sweep: 0.1,
            max_turn_views: 4,
            min_cells_per_turn_view: 40,
        }
    }
}

/// One view of the mast: where the head points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Pan, degrees, left positive.
    pub pan_deg: f64,
    /// Tilt, degrees, down positive.
    pub tilt_deg: f64,
    /// A close view of the ground beside the rover (a turn's sweep,
    /// [`WorldModel::turn_views`]): matched over [`CLOSE_DEPTH_M`] and kept from
    /// [`CLOSE_RANGE_M`] of horizontal distance, instead of the look's 1.5-30 m and 1-10 m.
    pub close: bool,
}

impl View {
    /// A view matched over the look's depth range (not close).
    pub fn new(pan_deg: f64, tilt_deg: f64) -> Self {
        View { pan_deg, tilt_deg, close: false }
    }
}

/// Depths a close view matches, metres (along camera 1's axis): the ground 0.3 to about
/// 2.7 m from the mast at tilts of [`CLOSE_TILT_DEG`], and a rock up to 0.3 m tall right
/// beside the rover.
pub const CLOSE_DEPTH_M: (f64, f64) = (1.2, 3.5);
/// Horizontal distances from camera 1 a close view keeps, metres.
pub const CLOSE_RANGE_M: (f64, f64) = (0.3, 2.5);
/// Tilts of the close views, degrees down: the ground from under the mast's head to
/// about 2.7 m from it.
pub const CLOSE_TILT_DEG: (f64, f64) = (45.0, 75.0);
/// Half the angle a close view is counted to cover around its aim, degrees (the mast's
/// views are 31.7 degrees wide and high).
const CLOSE_HALF_COVER_DEG: f64 = 12.0;

/// A stretch the executor asks to look along: the rover's position first, then the path
/// ahead; `path_index[i]` is the index in the executor's path of the vertex that point
/// `i` stands for (point 0, the rover, stands for the vertex it drives towards).
#[derive(Debug, Clone, PartialEq)]
pub struct Stretch {
    /// Site frame, metres.
    pub points_m: Vec<[f64; 2]>,
    /// Path vertex of each point.
    pub path_index: Vec<usize>,
    /// Clear ground the executor needs along it to drive on at all, metres: a blockage
    /// nearer than this widens the look and plans a detour.
    pub need_m: f64,
    /// The executor turns in place where the heading changes by more than this, radians
    /// (its `turn_in_place_rad`): those turns are checked for the belly pan's sweep.
    pub turn_in_place_rad: f64,
    /// Its first this many segments are driven in reverse (backing along the track to a
    /// branch point): the rover's heading on them is their direction turned about.
    pub reversed_segments: usize,
}

impl Stretch {
    /// Its length, metres.
    pub fn length_m(&self) -> f64 {
        vap_mapping::local::polyline_length_m(&self.points_m)
    }
}

/// What blocks a stretch, as the rover reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct SeenBlock {
    /// Where, site frame, metres.
    pub at_m: [f64; 2],
    /// How far along the stretch.
    pub along_m: f64,
    /// By what, in words (`rock 0.42 m above the footprint`, `unseen ground`, ...).
    pub by: String,
}

/// The answer to a look.
#[derive(Debug, Clone, PartialEq)]
pub struct Seen {
    /// The stretch is clear up to this far along it, metres (its length when clear).
    pub clear_m: f64,
    /// The stretch's length, metres.
    pub length_m: f64,
    /// What blocks it, if anything.
    pub blocked: Option<SeenBlock>,
    /// A way round the blockage on the local map, if one was found.
    pub detour: Option<Detour>,
    /// Captures taken.
    pub views: u32,
    /// Known posts of the fused model (5 cm).
    pub known_posts: u32,
    /// Compute time of the look on board (perception, fusion, hazards, check, detour),
    /// milliseconds of the processor's time (a measurement, not mission time).
    pub compute_ms: f64,
    /// The absolute fix of the look, made before the check.
    pub fix: FixAttempt,
    /// The visual odometry of the look's first capture on the fused map (`NoMap`: none
    /// on board), taken in before the fix.
    pub odometry: FixAttempt,
}

/// The name of the visual odometry (a capture registered on the fused map), as reported home.
pub const VISUAL_ODOMETRY: &str = "visual-odometry";

/// The name of the fix by registration of the local map on the orbital map, as reported home.
pub const DEM_REGISTRATION: &str = "dem-registration";

/// The absolute fix of a look ([`WorldModel::localise`]).
#[derive(Debug, Clone, PartialEq)]
pub enum FixAttempt {
    /// No orbital map on board: no fix tried.
    NoMap,
    /// The registration gave a fix that passed the estimate's gate: the map was moved by
    /// it and the look's pose corrected; the estimate must take the same fix.
    Accepted {
        /// The fix for the estimator.
        fix: AbsoluteFix,
        /// The registration it came from.
        registration: Box<Registration>,
        /// The time the registration took on board, milliseconds of wall time on its one
        /// thread (the registration does not run in parallel: on a loaded machine this is
        /// more than its processor time).
        compute_ms: f64,
    },
    /// No fix: why (the registration's refusal, or the estimate's gate).
    Refused {
        /// Why, in words.
        reason: String,
        /// The time it took, milliseconds of wall time on its one thread.
        compute_ms: f64,
    },
}

/// A look's answer for the executor: `request` is the executor's look number.
#[derive(Debug, Clone, PartialEq)]
pub struct Sight {
    /// The look it answers.
    pub request: u64,
    /// What was seen, or why the look failed.
    pub outcome: Result<Seen, String>,
}

/// What one capture added to the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fused {
    /// Points of the capture within range.
    pub points: usize,
    /// Vertical shift applied to them, metres (0 when too little overlap).
    pub vertical_shift_m: f64,
    /// Posts it shared with the model before.
    pub overlap_posts: usize,
}

/// The rover's model of the ground around it.
#[derive(Debug, Clone)]
pub struct WorldModel {
    mast: MastCameras,
    params: PerceptionParams,
    rover: TraversabilityParams,
    limits: RouteParams,
    detour: DetourParams,
    eyes: EyesParams,
    map: Option<LocalMap>,
    /// The orbital map on board (the route corridor Earth sent), if any.
    orbital: Option<std::sync::Arc<vap_dem::Dem>>,
    register: RegisterParams,
    /// The visual odometry's registration (None: no visual odometry).
    odometry: Option<RegisterParams>,
}

/// Bearing of `to` from `pose` relative to its heading, degrees in (-180, 180].
fn bearing_deg(pose: &Pose3, to: [f64; 2]) -> f64 {
    let b = (to[1] - pose.y_m).atan2(to[0] - pose.x_m) - pose.yaw_rad;
    vap_protocol::angle::wrap_pi(b).to_degrees()
}

/// The point `d` metres along the polyline (its end when shorter).
fn point_along(points_m: &[[f64; 2]], d: f64) -> [f64; 2] {
    let mut left = d;
    for s in points_m.windows(2) {
        let l = (s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1]);
        if l > 0.0 && left <= l {
            let f = left / l;
            return [s[0][0] + f * (s[1][0] - s[0][0]), s[0][1] + f * (s[1][1] - s[0][1])];
        }
        left -= l;
    }
    *points_m.last().expect("a stretch has points")
}

impl WorldModel {
    /// A model with nothing known yet.
    pub fn new(
        mast: MastCameras,
        params: PerceptionParams,
        rover: TraversabilityParams,
        limits: RouteParams,
        eyes: EyesParams,
    ) -> Result<Self, PerceptionError> {
        params.validate()?;
        Ok(WorldModel {
            mast,
            params,
            rover,
            limits,
            detour: DetourParams::default(),
            eyes,
            map: None,
            orbital: None,
            register: RegisterParams::default(),
            odometry: Some(odometry_register_params()),
        })
    }

    /// Sets the visual odometry's registration (None: the rover does without).
    pub fn set_odometry(&mut self, params: Option<RegisterParams>) {
        self.odometry = params;
    }

    /// The visual odometry of a capture (its points placed from `pose`, the estimate
    /// `prior`, standing): the capture's map registered on the fused map
    /// (`vap_mapping::register` with [`odometry_register_params`]), searched within
    /// four sigmas of the motion's uncertainty since the last stop ([`Localiser::anchor`];
    /// at least [`ODOMETRY_MIN_SEARCH_M`], at most [`ODOMETRY_MAX_SEARCH_M`], eight coarse
    /// steps either side); the measurement is the pose in the fused map's frame, gated by
    /// the estimate ([`Localiser::check_relative`]). `NoMap`: no visual odometry on board.
    pub fn odometry(&self, points: &[[f64; 3]], pose: &Pose3, prior: &Localiser) -> FixAttempt {
        let clock = Stopwatch::start();
        let Some(base) = self.odometry.as_ref() else { return FixAttempt::NoMap };
        let refused = |reason: String| FixAttempt::Refused { reason, compute_ms: 1e3 * clock.elapsed_s() };
        let Some(map) = self.map.as_ref() else { return refused("nothing seen yet".into()) };
        let reach_m = (4.0 * prior.motion_sigma_m()).clamp(ODOMETRY_MIN_SEARCH_M, ODOMETRY_MAX_SEARCH_M);
        let step = base.coarse_step_m.max(reach_m / 8.0);
        let search_m = (reach_m / step).ceil() * step;
        let params = RegisterParams { search_m, coarse_step_m: step, ..base.clone() };
        let centre = [pose.x_m, pose.y_m];
        let capture = match LocalMap::new(centre, self.params.half_size_m, self.params.cell_m) {
            Ok(mut c) => {
                c.add_points(points);
                c
            }
            Err(e) => return refused(e.to_string()),
        };
        // The fused map on 0.15 m posts, its gaps of up to two posts filled: the far
        // range's points leave holes, which would keep most samples out of a search.
        let reference = match map.coarsened(ODOMETRY_COARSENING) {
            Ok(m) => vap_mapping::orbital::fill_gaps_near(&m.dem(), ODOMETRY_FILL_POSTS),
            Err(e) => return refused(e.to_string()),
        };
        let registration = match register(&capture.dem(), &reference, centre, &params) {
            Ok(r) => r,
            Err(e) => return refused(e.to_string()),
        };
        let mut covariance = registration.covariance;
        covariance[(2, 2)] = ODOMETRY_YAW_SIGMA_RAD.powi(2);
        let fix = AbsoluteFix {
            pose: Pose2 {
                x_m: pose.x_m + registration.offset_m[0],
                y_m: pose.y_m + registration.offset_m[1],
                yaw_rad: pose.yaw_rad,
            },
            covariance,
        };
        if let Err(e) = prior.check_relative(&fix) {
            return refused(format!("the estimate's gate: {e}"));
        }
        FixAttempt::Accepted { fix, registration: Box::new(registration), compute_ms: 1e3 * clock.elapsed_s() }
    }

    /// Gives the model the orbital map to localise against (None: no fixes).
    pub fn set_orbital_map(&mut self, orbital: Option<std::sync::Arc<vap_dem::Dem>>) {
        self.orbital = orbital;
    }

    /// The absolute fix of the rover standing at `pose` (the estimate, `prior`): the
    /// fused local map registered on the orbital map (`vap_mapping::register`), the
    /// search window from the estimate's uncertainty (three sigmas, at least
    /// [`MIN_SEARCH_M`], at most [`MAX_SEARCH_M`], its coarse grid at most
    /// [`SEARCH_STEPS`] either side); a fix the estimate's gate refuses is
    /// refused. The fix's covariance is the registration's plus [`ORBITAL_FIX_FLOOR_M`]
    /// squared on x and y and [`ORBITAL_FIX_YAW_FLOOR_DEG`] squared on the heading. The
    /// caller moves the map by what the estimate takes of an accepted fix
    /// ([`Self::translate`]).
    pub fn localise(&self, pose: &Pose3, prior: &Localiser) -> FixAttempt {
        let clock = Stopwatch::start();
        let Some(orbital) = self.orbital.clone() else { return FixAttempt::NoMap };
        let refused = |reason: String| FixAttempt::Refused { reason, compute_ms: 1e3 * clock.elapsed_s() };
        let Some(map) = self.map.as_ref() else { return refused("nothing seen yet".into()) };
        let cov = prior.pose_covariance_matrix();
        let three_sigma_m = 3.0 * prior.sigma_m();
        let step = self.register.coarse_step_m.max(three_sigma_m.min(MAX_SEARCH_M) / SEARCH_STEPS);
        let search_m = ((three_sigma_m / step).ceil() * step).clamp(MIN_SEARCH_M, MAX_SEARCH_M);
        let yaw_step = self.register.yaw_step_deg;
        let yaw_search_deg = ((3.0 * cov[(2, 2)].max(0.0).sqrt().to_degrees() / yaw_step).ceil() * yaw_step)
            .clamp(yaw_step, MAX_YAW_SEARCH_DEG);
        let params = RegisterParams { search_m, coarse_step_m: step, yaw_search_deg, ..self.register.clone() };
        let registration = match register(&map.dem(), &orbital, [pose.x_m, pose.y_m], &params) {
            Ok(r) => r,
            Err(e) => return refused(e.to_string()),
        };
        let mut covariance = registration.covariance;
        covariance[(0, 0)] += ORBITAL_FIX_FLOOR_M.powi(2);
        covariance[(1, 1)] += ORBITAL_FIX_FLOOR_M.powi(2);
        covariance[(2, 2)] += ORBITAL_FIX_YAW_FLOOR_DEG.to_radians().powi(2);
        let fix = AbsoluteFix {
            pose: Pose2 {
                x_m: pose.x_m + registration.offset_m[0],
                y_m: pose.y_m + registration.offset_m[1],
                yaw_rad: vap_protocol::angle::wrap_pi(pose.yaw_rad + registration.yaw_rad),
            },
            covariance,
        };
        if let Err(e) = prior.check(&fix) {
            return refused(format!("the estimate's gate: {e}"));
        }
        FixAttempt::Accepted { fix, registration: Box::new(registration), compute_ms: 1e3 * clock.elapsed_s() }
    }

    /// Moves the fused map by `by_m` (the estimate's correction by a fix: the map was
    /// placed from the same wrong pose). The heading's correction is not applied to it.
    pub fn translate(&mut self, by_m: [f64; 2]) {
        if let Some(m) = self.map.as_mut() {
            m.translate(by_m);
        }
    }

    /// The mast's image size, pixels (the side of a square capture).
    pub fn image_size_px(&self) -> u32 {
        self.mast.image_size_px().0
    }

    /// The fused map, if anything was seen.
    pub fn map(&self) -> Option<&LocalMap> {
        self.map.as_ref()
    }

    /// The look's parameters.
    pub fn eyes(&self) -> &EyesParams {
        &self.eyes
    }

    /// The first views of a look along `stretch` from `pose` (module documentation).
    pub fn first_views(&self, stretch: &Stretch, pose: &Pose3) -> Vec<View> {
        let e = &self.eyes;
        let pan = bearing_deg(pose, point_along(&stretch.points_m, e.aim_m)).clamp(-170.0, 170.0);
        let mut views = vec![View::new(pan, e.far_tilt_deg)];
        let near_known = self.map.as_ref().is_some_and(|m| {
            let dem = m.dem();
            let n = (e.near_m / m.cell_m()).ceil() as usize;
            (0..=n).all(|k| {
                let p = point_along(&stretch.points_m, k as f64 * m.cell_m());
                let from_rover = (p[0] - pose.x_m).hypot(p[1] - pose.y_m);
                from_rover < e.standing_m || dem.sample(p[0], p[1]).is_some_and(f64::is_finite)
            })
        });
        if !near_known {
            views.push(View::new(pan, e.near_tilt_deg));
        }
        views
    }

    /// The side views of a look whose first views left the stretch blocked.
    pub fn side_views(&self, stretch: &Stretch, pose: &Pose3) -> Vec<View> {
        let e = &self.eyes;
        let pan = bearing_deg(pose, point_along(&stretch.points_m, e.aim_m));
        [-e.side_pan_deg, e.side_pan_deg]
            .iter()
            .map(|d| View::new((pan + d).clamp(-180.0, 180.0), e.far_tilt_deg))
            .collect()
    }

    /// Close views of the ground the turns in place along `points_m` (driven from `pose`,
    /// turning where the heading changes by more than `turn_in_place_rad`) would sweep
    /// the belly pan over, where the fine map does not know it: for every turn whose
    /// sweep is more than [`EyesParams::max_unknown_sweep`] unknown, its unknown cells
    /// within a close view's [`CLOSE_RANGE_M`] of the mast's head;
    /// then, greedily, the view (pan, and tilt within [`CLOSE_TILT_DEG`], from the mast's
    /// head on level ground) that covers the most of them within
    /// `CLOSE_HALF_COVER_DEG` (12 degrees) of its aim, while one covers at least
    /// [`EyesParams::min_cells_per_turn_view`] and up to
    /// [`EyesParams::max_turn_views`]. None before the first capture.
    pub fn turn_views(
        &self,
        points_m: &[[f64; 2]],
        reversed_segments: usize,
        pose: &Pose3,
        turn_in_place_rad: f64,
    ) -> Vec<View> {
        let Some(map) = self.map.as_ref() else { return Vec::new() };
        let e = &self.eyes;
        let fine = map.dem();
        let mut unknown = Vec::new();
        for t in turns_in_place(pose.yaw_rad, points_m, reversed_segments, turn_in_place_rad) {
            let cover = sweep_of_turn(&fine, &self.rover, &t);
            if cover.unknown_fraction() > e.max_unknown_sweep {
                unknown.extend(cover.unknown_m);
            }
        }
        // Each cell's aim from the head: pan from the rover's heading, tilt down.
        let [hx, hy, hz] = self.mast.head_rover_m;
        let (s, c) = pose.yaw_rad.sin_cos();
        // Only the cells a close view keeps (within [`CLOSE_RANGE_M`] of the head): a
        // farther turn's sweep waits for a look from nearer.
        let aims: Vec<(f64, f64)> = unknown
            .iter()
            .filter_map(|p| {
                let (dx, dy) = (p[0] - pose.x_m, p[1] - pose.y_m);
                let (fx, fy) = (c * dx + s * dy - hx, -s * dx + c * dy - hy);
                let tilt = hz.atan2(fx.hypot(fy)).to_degrees().clamp(CLOSE_TILT_DEG.0, CLOSE_TILT_DEG.1);
                (fx.hypot(fy) <= CLOSE_RANGE_M.1).then(|| (fy.atan2(fx).to_degrees(), tilt))
            })
            .collect();
        let covers = |aim: (f64, f64), cell: (f64, f64)| {
            let dpan = vap_protocol::angle::wrap_pi((cell.0 - aim.0).to_radians()).to_degrees();
            dpan.abs() <= CLOSE_HALF_COVER_DEG && (cell.1 - aim.1).abs() <= CLOSE_HALF_COVER_DEG
        };
        let mut left: Vec<(f64, f64)> = aims;
        let mut views = Vec::new();
        while views.len() < e.max_turn_views && !left.is_empty() {
            let (best, n) = left
                .iter()
                .map(|&a| (a, left.iter().filter(|&&b| covers(a, b)).count()))
                .fold(((0.0, 0.0), 0usize), |m, x| if x.1 > m.1 { x } else { m });
            if n < e.min_cells_per_turn_view.max(1) {
                break;
            }
            left.retain(|&b| !covers(best, b));
            views.push(View { pan_deg: best.0.clamp(-180.0, 180.0), tilt_deg: best.1, close: true });
        }
        views
    }

    /// The points of one capture (cameras 1, 2, 3 as `(width, height, pixels)`) taken at
    /// `view` from `pose` (the estimate at the capture), site frame, not yet fused.
    pub fn capture(
        &self,
        view: View,
        images: [(u32, u32, Vec<u8>); 3],
        pose: &Pose3,
    ) -> Result<Vec<[f64; 3]>, PerceptionError> {
        let finite = [pose.x_m, pose.y_m, pose.z_m, pose.roll_rad, pose.pitch_rad, pose.yaw_rad];
        if !finite.iter().all(|v| v.is_finite()) {
            return Err(PerceptionError::BadPose(*pose));
        }
        let grey = self.images(images)?;
        let cams = self.mast.rover_from_camera(view.pan_deg, view.tilt_deg);
        let close;
        let params = if view.close {
            let mut p = self.params.clone();
            (p.matching.min_depth_m, p.matching.max_depth_m) = CLOSE_DEPTH_M;
            (p.min_range_m, p.max_range_m) = CLOSE_RANGE_M;
            close = p;
            &close
        } else {
            &self.params
        };
        let (points, _, _) = capture_points([&grey[0], &grey[1], &grey[2]], &cams, &world_from_rover(pose), params)?;
        Ok(points)
    }

    /// Adds a capture's points (placed from `pose`) to the model: shifted vertically by
    /// the median difference with the posts the model already knew, then post by post.
    pub fn add(&mut self, mut points: Vec<[f64; 3]>, pose: &Pose3) -> Result<Fused, PerceptionError> {
        let centre = [pose.x_m, pose.y_m];
        let map = match self.map.as_mut() {
            Some(m) => {
                m.recentre(centre)?;
                m
            }
            None => self.map.insert(LocalMap::new(centre, self.params.half_size_m, self.params.cell_m)?),
        };
        // Vertical registration against what the model already knew.
        let mut capture = LocalMap::new(centre, self.params.half_size_m, self.params.cell_m)?;
        capture.add_points(&points);
        let (old, new) = (map.dem(), capture.dem());
        let mut diffs: Vec<f64> = old
            .heights()
            .iter()
            .zip(new.heights())
            .filter(|(a, b)| a.is_finite() && b.is_finite())
            .map(|(a, b)| f64::from(*b) - f64::from(*a))
            .collect();
        let overlap_posts = diffs.len();
        let mut shift = 0.0;
        if overlap_posts >= self.eyes.min_overlap_posts {
            diffs.sort_by(f64::total_cmp);
            shift = -diffs[diffs.len() / 2];
            points.iter_mut().for_each(|p| p[2] += shift);
        }
        map.add_points(&points);
        Ok(Fused { points: points.len(), vertical_shift_m: shift, overlap_posts })
    }

    /// A capture's three images (cameras 1, 2, 3 as `(width, height, pixels)`), checked
    /// against the mast's image size.
    fn images(&self, images: [(u32, u32, Vec<u8>); 3]) -> Result<Vec<GrayImage>, PerceptionError> {
        let (ew, eh) = self.mast.image_size_px();
        let mut grey = Vec::with_capacity(3);
        for (k, (w, h, px)) in images.into_iter().enumerate() {
            if (w, h) != (ew, eh) || px.len() != w as usize * h as usize {
                return Err(PerceptionError::ImageSize {
                    camera: k as u8 + 1,
                    width: w,
                    height: h,
                    bytes: px.len(),
                    expected_w: ew,
                    expected_h: eh,
                });
            }
            grey.push(GrayImage::from_vec(w as usize, h as usize, px).map_err(LocalError::from)?);
        }
        Ok(grey)
    }

    /// Adds one capture of the worksite's panorama, taken at `view` from `pose`, to
    /// `worksite` (its points with their grey levels, and camera 1's raw view).
    pub fn add_to_worksite(
        &self,
        worksite: &mut Worksite,
        view: View,
        images: [(u32, u32, Vec<u8>); 3],
        pose: &Pose3,
    ) -> Result<usize, PerceptionError> {
        let finite = [pose.x_m, pose.y_m, pose.z_m, pose.roll_rad, pose.pitch_rad, pose.yaw_rad];
        if !finite.iter().all(|v| v.is_finite()) {
            return Err(PerceptionError::BadPose(*pose));
        }
        let grey = self.images(images)?;
        let cams = self.mast.rover_from_camera(view.pan_deg, view.tilt_deg);
        let samples = capture_samples([&grey[0], &grey[1], &grey[2]], &cams, &world_from_rover(pose), &self.params)?;
        Ok(worksite.add_capture(&samples, &grey[0]))
    }

    /// The hazard map of the fused model (`None` before the first capture).
    pub fn hazards(&self) -> Result<Option<HazardMap>, PerceptionError> {
        match &self.map {
            Some(m) => {
                let dem = m.coarsened(self.params.hazard_factor)?.dem();
                Ok(Some(hazard_map_known(&dem, &self.rover, self.eyes.min_known_for_hazard)?))
            }
            None => Ok(None),
        }
    }

    /// The stretch against the fused model (module documentation, step 3), with a detour
    /// when `plan` and blocked. `views` and `compute_ms` are left for the caller.
    pub fn see(&self, stretch: &Stretch, pose: &Pose3, plan: bool) -> Result<Seen, PerceptionError> {
        let length_m = stretch.length_m();
        let mut seen = Seen {
            clear_m: 0.0,
            length_m,
            blocked: None,
            detour: None,
            views: 0,
            known_posts: self.map.as_ref().map_or(0, |m| m.known_count() as u32),
            compute_ms: 0.0,
            fix: FixAttempt::NoMap,
            odometry: FixAttempt::NoMap,
        };
        let (Some(hz), Some(fine)) = (self.hazards()?, self.map.as_ref().map(LocalMap::dem)) else {
            seen.blocked = Some(SeenBlock { at_m: stretch.points_m[0], along_m: 0.0, by: "nothing seen yet".into() });
            return Ok(seen);
        };
        // Skip the leading unknown samples the rover stands on.
        let mut start = 0.0;
        let step = hz.grid().spacing();
        while start < length_m {
            let p = point_along(&stretch.points_m, start);
            let near = (p[0] - pose.x_m).hypot(p[1] - pose.y_m) < self.eyes.standing_m;
            if !(near && hz.class_at_m(p[0], p[1]).0 == Traversability::Unknown) {
                break;
            }
            start += step;
        }
        let start = start.min(length_m);
        let rest = sub_polyline(&stretch.points_m, start);
        let check = if rest.len() >= 2 {
            // The rover stands where the stretch starts, without a belly contact.
            let standing = Some(([pose.x_m, pose.y_m], pose.yaw_rad));
            let belly =
                BellyCheck { fine: &fine, rover: &self.rover, min_known: self.eyes.min_known_for_belly, standing };
            check_stretch_with_belly(&rest, &hz, None, &self.limits, &belly)?
        } else {
            vap_mapping::local::StretchCheck {
                length_m: 0.0,
                checked_m: 0.0,
                local_m: 0.0,
                orbital_m: 0.0,
                blocked: None,
            }
        };
        // The turns in place along it: the belly pan's corners sweep beyond the footprint.
        let turns = |points_m: &[[f64; 2]], reversed: usize| {
            check_turns(&fine, &self.rover, pose.yaw_rad, points_m, reversed, stretch.turn_in_place_rad)
        };
        let turn = turns(&stretch.points_m, stretch.reversed_segments)?;
        let ahead = check.blocked.map(|b| (start + b.along_m, b));
        let blocked = match (ahead, turn) {
            (Some((along, b)), Some(t)) if along < t.along_m => Some((along, b)),
            (_, Some(t)) => Some((t.along_m, t)),
            (ahead, None) => ahead,
        };
        match blocked {
            None => seen.clear_m = length_m,
            Some((along, b)) => {
                // A hazard right where the skipped ground ends borders that ground: none
                // of it is clear. (Unseen ground there is only the view's edge.)
                let hazard = !matches!(b.by, BlockedBy::Unknown);
                let bordering = !matches!(b.by, BlockedBy::Turn { .. }) && along - start < step;
                seen.clear_m = if hazard && start > 0.0 && bordering { 0.0 } else { along };
                seen.blocked = Some(SeenBlock { at_m: b.at_m, along_m: along, by: describe(&b) });
                if plan && along < stretch.need_m {
                    let mut detour_params = self.detour.clone();
                    detour_params.standing_m = self.eyes.standing_m;
                    let detour = plan_detour(&stretch.points_m, along, &hz, &self.limits, &detour_params)?;
                    // A detour whose own turns would sweep the pan over a rock is none.
                    seen.detour = match detour {
                        Some(d) => {
                            let path: Vec<[f64; 2]> =
                                std::iter::once(stretch.points_m[0]).chain(d.points_m.iter().copied()).collect();
                            turns(&path, 0)?.is_none().then_some(d)
                        }
                        None => None,
                    };
                }
            }
        }
        Ok(seen)
    }
}

/// The part of `points_m` from `from_m` along it to its end.
fn sub_polyline(points_m: &[[f64; 2]], from_m: f64) -> Vec<[f64; 2]> {
    let mut out = vec![point_along(points_m, from_m)];
    let mut along = 0.0;
    for s in points_m.windows(2) {
        along += (s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1]);
        if along > from_m + 1e-9 {
            out.push(s[1]);
        }
    }
    out
}

/// A blockage in words.
fn describe(b: &Blockage) -> String {
    match &b.by {
        BlockedBy::LocalHazard { cause, step_m, bump_m, roughness_m, slope_deg } => {
            use vap_mapping::local::cause as c;
            let mut parts = Vec::new();
            if cause & c::BUMP != 0 {
                parts.push(format!("a rock {bump_m:.2} m above the footprint"));
            }
            if cause & c::STEP != 0 {
                parts.push(format!("a step of {step_m:.2} m"));
            }
            if cause & c::ROUGHNESS != 0 {
                parts.push(format!("roughness {roughness_m:.2} m"));
            }
            if cause & c::TILT != 0 {
                parts.push(format!("a slope of {slope_deg:.1} deg"));
            }
            if parts.is_empty() {
                parts.push("a hazard".into());
            }
            parts.join(", ")
        }
        BlockedBy::Tilt { pitch_deg, roll_deg } => format!("tilt: pitch {pitch_deg:.1} deg, roll {roll_deg:.1} deg"),
        BlockedBy::OrbitalHazard => "a hazard on the orbital map".into(),
        BlockedBy::Unknown => "unseen ground".into(),
        BlockedBy::Belly { height_m } => format!("a rock {height_m:.2} m high under the belly"),
        BlockedBy::Turn { height_m, turn_deg } => {
            format!("a rock {height_m:.2} m high in the sweep of a {turn_deg:.0} deg turn in place")
        }
    }
}

/// What the look cycle wants next.
#[derive(Debug, Clone, PartialEq)]
pub enum Next {
    /// Capture this view and fuse it.
    Capture(View),
    /// The look is over: report this.
    Done(Box<Sight>),
}

/// A capture whose visual odometry was refused, waiting for the look's near view to try.
#[derive(Debug, Clone)]
struct Held {
    points: Vec<[f64; 3]>,
    reason: String,
    compute_ms: f64,
}

/// Lays a capture's `points` (placed from a pose at `centre`) where `registration` puts
/// them: turned about the centre by its heading offset, moved by its offset.
fn lay(points: &mut [[f64; 3]], centre: [f64; 2], registration: &Registration) {
    let (s, c) = registration.yaw_rad.sin_cos();
    let ([cx, cy], t) = (centre, registration.offset_m);
    for p in points.iter_mut() {
        let (dx, dy) = (p[0] - cx, p[1] - cy);
        p[0] = cx + c * dx - s * dy + t[0];
        p[1] = cy + s * dx + c * dy + t[1];
    }
}

/// One look, from the executor's request to its [`Sight`] (module documentation).
#[derive(Debug, Clone)]
pub struct LookCycle {
    request: u64,
    stretch: Stretch,
    pose: Pose3,
    /// The estimate the look was asked from (for the searches and gates), taking in the
    /// look's visual odometry and fix as the rover's estimator will.
    prior: Option<Localiser>,
    /// The look's visual odometry, once tried.
    odometry: Option<FixAttempt>,
    /// The first capture, its odometry refused, out of the map while its near view tries.
    held: Option<Held>,
    /// The look's fix, once tried.
    fix: Option<FixAttempt>,
    pending: std::collections::VecDeque<View>,
    widened: bool,
    /// The close views of the stretch's turns were asked for (or none was needed).
    turns_looked: bool,
    /// The close views of the detour's turns were asked for (or none was needed).
    detour_looked: bool,
    views: u32,
    compute_s: f64,
}

impl LookCycle {
    /// Starts a look: its first capture (or, with nothing to look along, its answer).
    /// With the estimate `prior`, the look tries an absolute fix once its first views are
    /// fused ([`WorldModel::localise`]), before the check.
    pub fn start(
        world: &WorldModel,
        request: u64,
        stretch: Stretch,
        pose: Pose3,
        prior: Option<Localiser>,
    ) -> (Self, Next) {
        let pending = world.first_views(&stretch, &pose).into();
        let mut cycle = LookCycle {
            request,
            stretch,
            pose,
            prior,
            odometry: None,
            held: None,
            fix: None,
            pending,
            widened: false,
            turns_looked: false,
            detour_looked: false,
            views: 0,
            compute_s: 0.0,
        };
        let next = cycle.pending.pop_front().map(Next::Capture).expect("a look has a first view");
        (cycle, next)
    }

    /// The look's number.
    pub fn request(&self) -> u64 {
        self.request
    }

    /// The pose the look was asked from.
    pub fn pose(&self) -> &Pose3 {
        &self.pose
    }

    /// Fuses the images of the capture of `view` into `world` and says what comes next.
    /// Runs the perception: call it off the async runtime.
    pub fn captured(&mut self, world: &mut WorldModel, view: View, images: [(u32, u32, Vec<u8>); 3]) -> Next {
        let clock = Stopwatch::start();
        self.views += 1;
        let failed = |views: u32, e: PerceptionError| {
            format!("capture {views} at pan {:.0} tilt {:.0}: {e}", view.pan_deg, view.tilt_deg)
        };
        let mut points = match world.capture(view, images, &self.pose) {
            Ok(p) => p,
            Err(e) => return self.fail(failed(self.views, e)),
        };
        if self.odometry.is_none()
            && let Some(prior) = self.prior.as_mut()
        {
            // The look's first capture (or, that refused, its near view), on the map the
            // looks before placed.
            let odometry = world.odometry(&points, &self.pose, prior);
            match (&odometry, self.held.take()) {
                (FixAttempt::Accepted { fix, registration, .. }, held) => {
                    let centre = [self.pose.x_m, self.pose.y_m];
                    let mut all = held.map(|h| h.points).unwrap_or_default();
                    all.append(&mut points);
                    points = all;
                    lay(&mut points, centre, registration);
                    let anchor = prior.anchor_pose();
                    if prior.relative_fix(fix).is_ok() {
                        // The measurement also moves the estimate at the last stop (the
                        // wheels' scale it teaches was the slip of the legs before): the
                        // map, placed from that estimate, moves with it, and the capture
                        // with the map.
                        let after = prior.anchor_pose();
                        let moved = [after.x_m - anchor.x_m, after.y_m - anchor.y_m];
                        world.translate(moved);
                        for p in points.iter_mut() {
                            p[0] += moved[0];
                            p[1] += moved[1];
                        }
                        let to = prior.pose();
                        self.follow(to);
                    }
                    self.odometry = Some(odometry);
                }
                (FixAttempt::Refused { reason, compute_ms }, None)
                    if world.map().is_some() && world.eyes().near_tilt_deg != view.tilt_deg && !view.close =>
                {
                    // Tried again on a near view (the ground close ahead, seen densely,
                    // which the look before saw from nearer than the far view's): the
                    // capture waits, out of the map, so that the near view is registered
                    // on the looks before only.
                    self.held = Some(Held { points, reason: reason.clone(), compute_ms: *compute_ms });
                    let near = View::new(view.pan_deg, world.eyes().near_tilt_deg);
                    if self.pending.front() != Some(&near) {
                        self.pending.push_front(near);
                    }
                    self.compute_s += clock.elapsed_s();
                    return Next::Capture(self.pending.pop_front().expect("the near view"));
                }
                (FixAttempt::Refused { reason, compute_ms }, Some(held)) => {
                    self.odometry = Some(FixAttempt::Refused {
                        reason: format!("{}; the near view: {reason}", held.reason),
                        compute_ms: held.compute_ms + compute_ms,
                    });
                    let mut all = held.points;
                    all.append(&mut points);
                    points = all;
                }
                (_, held) => {
                    let mut all = held.map(|h| h.points).unwrap_or_default();
                    all.append(&mut points);
                    points = all;
                    self.odometry = Some(odometry);
                }
            }
        }
        if let Err(e) = world.add(points, &self.pose) {
            return self.fail(failed(self.views, e));
        }
        if let Some(v) = self.pending.pop_front() {
            self.compute_s += clock.elapsed_s();
            return Next::Capture(v);
        }
        if self.fix.is_none()
            && let Some(prior) = self.prior.as_mut()
        {
            let fix = world.localise(&self.pose, prior);
            if let FixAttempt::Accepted { fix: f, .. } = &fix
                && let Ok(c) = prior.fix(f)
            {
                // The map moves with the estimate; the look goes on from it, as the executor will.
                world.translate(c.moved_m);
                let to = prior.pose();
                self.follow(to);
            }
            self.fix = Some(fix);
        }
        if !self.turns_looked {
            self.turns_looked = true;
            let s = &self.stretch;
            self.pending.extend(world.turn_views(&s.points_m, s.reversed_segments, &self.pose, s.turn_in_place_rad));
            if let Some(v) = self.pending.pop_front() {
                self.compute_s += clock.elapsed_s();
                return Next::Capture(v);
            }
        }
        let mut seen = match world.see(&self.stretch, &self.pose, self.widened) {
            Err(e) => return self.fail(e.to_string()),
            Ok(seen) => seen,
        };
        if seen.clear_m < self.stretch.need_m && !self.widened {
            self.widened = true;
            self.pending.extend(world.side_views(&self.stretch, &self.pose));
        } else if let Some(d) = seen.detour.as_ref().filter(|_| !self.detour_looked) {
            // The detour's turns, before the rover takes it.
            self.detour_looked = true;
            let path: Vec<[f64; 2]> =
                std::iter::once(self.stretch.points_m[0]).chain(d.points_m.iter().copied()).collect();
            self.pending.extend(world.turn_views(&path, 0, &self.pose, self.stretch.turn_in_place_rad));
        }
        self.compute_s += clock.elapsed_s();
        if let Some(v) = self.pending.pop_front() {
            return Next::Capture(v);
        }
        seen.views = self.views;
        seen.compute_ms = 1e3 * self.compute_s;
        seen.fix = self.fix.clone().unwrap_or(FixAttempt::NoMap);
        seen.odometry = self.odometry.clone().unwrap_or(FixAttempt::NoMap);
        Next::Done(Box::new(Sight { request: self.request, outcome: Ok(seen) }))
    }

    /// The look goes on from the estimate `to` (the visual odometry's or the fix's
    /// correction), its stretch's start moved with it.
    fn follow(&mut self, to: Pose2) {
        let (dx, dy) = (to.x_m - self.pose.x_m, to.y_m - self.pose.y_m);
        self.pose.x_m = to.x_m;
        self.pose.y_m = to.y_m;
        self.pose.yaw_rad = to.yaw_rad;
        if let Some(p) = self.stretch.points_m.first_mut() {
            *p = [p[0] + dx, p[1] + dy];
        }
    }

    /// The look fails: the capture did not come back, or could not be used.
    pub fn fail(&self, reason: String) -> Next {
        Next::Done(Box::new(Sight { request: self.request, outcome: Err(reason) }))
    }
}

/// Tilt of the worksite's panorama, degrees (down): the ground from about 1.5 to 6 m.
pub const WORKSITE_TILT_DEG: f64 = 30.0;
/// Post spacing of the worksite model, metres.
pub const WORKSITE_CELL_M: f64 = 0.05;

/// The worksite model made: the product's files and what it cost.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelledWorksite {
    /// The product's name.
    pub product: String,
    /// Captures fused.
    pub captures: u32,
    /// Fraction of the modelled square with a height.
    pub known_fraction: f64,
    /// The files (DEM, ortho-image, views).
    pub files: Vec<ProductFile>,
    /// Computation on board, milliseconds (waiting for captures not counted).
    pub compute_ms: f64,
}

/// The answer to a worksite request.
#[derive(Debug, Clone, PartialEq)]
pub struct Modelled {
    /// The request it answers.
    pub request: u64,
    /// The model, or why there is none.
    pub outcome: Result<ModelledWorksite, String>,
}

/// What the worksite cycle wants next.
#[derive(Debug, Clone, PartialEq)]
pub enum WorksiteNext {
    /// Capture this view and add it.
    Capture(View),
    /// The model is made (or failed): report this.
    Done(Modelled),
}

/// One `model_worksite`, from the request to its [`Modelled`] (module documentation).
#[derive(Debug, Clone)]
pub struct WorksiteCycle {
    request: u64,
    product: String,
    pose: Pose3,
    pending: std::collections::VecDeque<View>,
    model: Worksite,
    compute_s: f64,
}

impl WorksiteCycle {
    /// Starts the panorama: its first capture, or the failure (a bad window).
    pub fn start(request: u64, product: &str, views: u32, radius_m: f64, pose: Pose3) -> (Option<Self>, WorksiteNext) {
        let model = match Worksite::new([pose.x_m, pose.y_m], radius_m, WORKSITE_CELL_M) {
            Ok(m) => m,
            Err(e) => return (None, WorksiteNext::Done(Modelled { request, outcome: Err(e.to_string()) })),
        };
        let mut pending: std::collections::VecDeque<View> = panorama_pans_deg(views.max(1) as usize)
            .into_iter()
            .map(|pan_deg| View::new(pan_deg, WORKSITE_TILT_DEG))
            .collect();
        let first = pending.pop_front().expect("at least one view");
        let cycle = WorksiteCycle { request, product: product.to_string(), pose, pending, model, compute_s: 0.0 };
        (Some(cycle), WorksiteNext::Capture(first))
    }

    /// The request's number.
    pub fn request(&self) -> u64 {
        self.request
    }

    /// One capture came back: add it; the next view, or the model made.
    pub fn captured(&mut self, world: &WorldModel, view: View, images: [(u32, u32, Vec<u8>); 3]) -> WorksiteNext {
        let clock = Stopwatch::start();
        if let Err(e) = world.add_to_worksite(&mut self.model, view, images, &self.pose) {
            return self.fail(format!("capture {} at pan {:.0}: {e}", self.model.captures() + 1, view.pan_deg));
        }
        if let Some(v) = self.pending.pop_front() {
            self.compute_s += clock.elapsed_s();
            return WorksiteNext::Capture(v);
        }
        let files = match self.model.products(&self.product) {
            Ok(f) => f,
            Err(e) => return self.fail(e.to_string()),
        };
        self.compute_s += clock.elapsed_s();
        WorksiteNext::Done(Modelled {
            request: self.request,
            outcome: Ok(ModelledWorksite {
                product: self.product.clone(),
                captures: self.model.captures() as u32,
                known_fraction: self.model.known_fraction(),
                files,
                compute_ms: 1e3 * self.compute_s,
            }),
        })
    }

    /// The panorama fails: a capture did not come back, or could not be used.
    pub fn fail(&self, reason: String) -> WorksiteNext {
        WorksiteNext::Done(Modelled { request: self.request, outcome: Err(reason) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bearings_and_points_along_a_stretch() {
        let pose =
            Pose3 { x_m: 1.0, y_m: 1.0, z_m: 0.0, roll_rad: 0.0, pitch_rad: 0.0, yaw_rad: 0.5 * std::f64::consts::PI };
        assert!((bearing_deg(&pose, [1.0, 5.0])).abs() < 1e-9);
        assert!((bearing_deg(&pose, [0.0, 1.0]) - 90.0).abs() < 1e-9);
        let line = [[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]];
        assert_eq!(point_along(&line, 5.0), [3.0, 2.0]);
        assert_eq!(point_along(&line, 50.0), [3.0, 4.0]);
        assert_eq!(sub_polyline(&line, 1.0), vec![[1.0, 0.0], [3.0, 0.0], [3.0, 4.0]]);
        assert_eq!(sub_polyline(&line, 3.0), vec![[3.0, 0.0], [3.0, 4.0]]);
    }
}
