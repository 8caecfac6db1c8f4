//! Calibration from point correspondences: Zhang's closed-form initialisation from plane
//! homographies, then Levenberg-Marquardt on the reprojection error of all intrinsics,
//! distortion and per-view poses together.
//!
//! Why numeric derivatives: the Jacobian is taken by central differences through the same
//! projection code the daemon uses, so the optimiser can never disagree with the model (and the
//! fisheye and rational models need no separate derivative code). The problem is block-sparse
//! (a pose only moves its own view's residuals), which the normal equations exploit: a view costs
//! 6 + intrinsic-count projections per point per iteration, not one per parameter.

use crate::geometry::{CameraModel, Distortion, Intrinsics, Pose};
use crate::{Error, Result};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

/// Which lens model to fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelKind {
    /// plumb_bob: k1, k2, p1, p2, k3.
    PlumbBob,
    /// rational_polynomial: k1..k6, p1, p2.
    Rational,
    /// equidistant fisheye: k1..k4.
    Fisheye,
}

impl ModelKind {
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "plumb_bob" | "pinhole" | "brown_conrady" | "radtan" => Ok(Self::PlumbBob),
            "rational_polynomial" | "rational" => Ok(Self::Rational),
            "equidistant" | "fisheye" | "kannala_brandt" => Ok(Self::Fisheye),
            other => Err(Error::config(
                "model",
                format!(
                    "`{other}` is not a model; use plumb_bob, rational_polynomial or equidistant"
                ),
            )),
        }
    }

    fn coefficient_count(self) -> usize {
        match self {
            Self::PlumbBob => 5,
            Self::Rational => 8,
            Self::Fisheye => 4,
        }
    }

    /// Index of the radial coefficient k_n (1-based) in ROS coefficient order.
    fn radial_index(self, n: usize) -> usize {
        match self {
            Self::Fisheye => n - 1,
            _ => match n {
                1 => 0,
                2 => 1,
                m => m + 1,
            },
        }
    }

    fn max_radial(self) -> usize {
        match self {
            Self::PlumbBob => 3,
            Self::Rational => 6,
            Self::Fisheye => 4,
        }
    }

    fn distortion(self, d: &[f64]) -> Distortion {
        let name = match self {
            Self::PlumbBob => "plumb_bob",
            Self::Rational => "rational_polynomial",
            Self::Fisheye => "equidistant",
        };
        Distortion::from_ros(name, d).unwrap_or(Distortion::None)
    }
}

/// What to estimate.
#[derive(Clone, Debug)]
pub struct CalibrationOptions {
    pub model: ModelKind,
    /// Keep fy / fx at the initial ratio (1 unless an initial guess says otherwise).
    pub fix_aspect_ratio: bool,
    /// p1 = p2 = 0 (pinhole models only).
    pub zero_tangential: bool,
    /// Keep the principal point at the initial guess (the image centre without one).
    pub fix_principal_point: bool,
    /// How many radial terms are free, counted from k1; `None` means all of the model's.
    pub radial_terms: Option<usize>,
    /// Start from these intrinsics and distortion instead of Zhang's initialisation; required
    /// for non-planar targets.
    pub initial: Option<CameraModel>,
    pub max_iterations: usize,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        Self {
            model: ModelKind::PlumbBob,
            fix_aspect_ratio: false,
            zero_tangential: false,
            fix_principal_point: false,
            radial_terms: None,
            initial: None,
            max_iterations: 100,
        }
    }
}

/// One view: known target points and where they were seen.
#[derive(Clone, Debug)]
pub struct View {
    pub name: String,
    pub object: Vec<[f64; 3]>,
    pub image: Vec<[f64; 2]>,
}

/// Standard deviations of the estimated parameters (0 for fixed ones).
#[derive(Clone, Debug, PartialEq)]
pub struct ParamStd {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// In ROS coefficient order.
    pub distortion: Vec<f64>,
}

#[derive(Clone, Debug)]
pub struct Calibration {
    pub model: CameraModel,
    /// Root mean square reprojection error over all points, pixels.
    pub rms: f64,
    pub poses: Vec<Pose>,
    pub per_view_rms: Vec<f64>,
    /// Views whose error is far above the others' (robust z-score).
    pub outliers: Vec<bool>,
    pub std_dev: ParamStd,
    pub iterations: usize,
}

/// Index layout of the intrinsic block: fx fy cx cy d0..dn.
const NK: usize = 4;

struct Problem<'a> {
    views: &'a [View],
    width: u32,
    height: u32,
    kind: ModelKind,
    /// Full intrinsic vector (fx fy cx cy d...) at the fixed values.
    base: Vec<f64>,
    /// Indices of free intrinsic parameters (into the full vector); fy tied to fx when fixed.
    free: Vec<usize>,
    aspect: Option<f64>,
}

impl Problem<'_> {
    fn n_int(&self) -> usize {
        self.free.len()
    }

    /// The full intrinsic vector for the free parameters `x`.
    fn expand(&self, x: &[f64]) -> Vec<f64> {
        let mut full = self.base.clone();
        for (k, &i) in self.free.iter().enumerate() {
            full[i] = x[k];
        }
        if let Some(a) = self.aspect {
            full[1] = a * full[0];
        }
        full
    }

    fn model(&self, full: &[f64]) -> CameraModel {
        CameraModel {
            width: self.width,
            height: self.height,
            intrinsics: Intrinsics {
                fx: full[0],
                fy: full[1],
                cx: full[2],
                cy: full[3],
                skew: 0.0,
            },
            distortion: self.kind.distortion(&full[NK..]),
        }
    }

    /// Residuals (projected - observed) of one view into `out` (2 per point); false if a point
    /// does not project.
    fn view_residuals(&self, m: &CameraModel, pose: &[f64], v: &View, out: &mut [f64]) -> bool {
        let p = Pose::from_rvec([pose[0], pose[1], pose[2]], [pose[3], pose[4], pose[5]]);
        for (k, (o, i)) in v.object.iter().zip(&v.image).enumerate() {
            match m.project_limited(p.to_camera(*o), std::f64::consts::PI) {
                Some(px) if px[0].is_finite() && px[1].is_finite() => {
                    out[2 * k] = px[0] - i[0];
                    out[2 * k + 1] = px[1] - i[1];
                }
                _ => return false,
            }
        }
        true
    }

    /// Sum of squared residuals; None if any point fails to project.
    fn cost(&self, x: &[f64]) -> Option<f64> {
        let ni = self.n_int();
        let m = self.model(&self.expand(&x[..ni]));
        let mut total = 0.0;
        let mut buf = Vec::new();
        for (vi, v) in self.views.iter().enumerate() {
            buf.resize(2 * v.object.len(), 0.0);
            if !self.view_residuals(&m, &x[ni + 6 * vi..ni + 6 * vi + 6], v, &mut buf) {
                return None;
            }
            total += buf.iter().map(|r| r * r).sum::<f64>();
        }
        total.is_finite().then_some(total)
    }

    /// Normal equations J^T J and J^T r at `x`, using the block structure.
    fn normal_equations(&self, x: &[f64]) -> Option<(DMatrix<f64>, DVector<f64>)> {
        let ni = self.n_int();
        let n = x.len();
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut g = DVector::<f64>::zeros(n);
        let full = self.expand(&x[..ni]);
        let m0 = self.model(&full);
        // Per-intrinsic perturbed models, shared across views.
        let mut models = Vec::with_capacity(ni);
        let mut steps = Vec::with_capacity(ni);
        for k in 0..ni {
            let h = 1e-6 * x[k].abs().max(1e-2);
            let mut xp = x[..ni].to_vec();
            xp[k] += h;
            let mut xm = x[..ni].to_vec();
            xm[k] -= h;
            models.push((self.model(&self.expand(&xp)), self.model(&self.expand(&xm))));
            steps.push(h);
        }
        let (mut r0, mut rp, mut rm) = (Vec::new(), Vec::new(), Vec::new());
        let mut jac = Vec::new();
        for (vi, v) in self.views.iter().enumerate() {
            let nr = 2 * v.object.len();
            let off = ni + 6 * vi;
            let pose = &x[off..off + 6];
            r0.resize(nr, 0.0);
            rp.resize(nr, 0.0);
            rm.resize(nr, 0.0);
            if !self.view_residuals(&m0, pose, v, &mut r0) {
                return None;
            }
            // Columns: the free intrinsics, then this view's six pose parameters.
            let nc = ni + 6;
            jac.clear();
            jac.resize(nr * nc, 0.0);
            for k in 0..ni {
                let (mp, mm) = &models[k];
                if !self.view_residuals(mp, pose, v, &mut rp)
                    || !self.view_residuals(mm, pose, v, &mut rm)
                {
                    return None;
                }
                for r in 0..nr {
                    jac[r * nc + k] = (rp[r] - rm[r]) / (2.0 * steps[k]);
                }
            }
            for k in 0..6 {
                let h = 1e-6 * pose[k].abs().max(1e-2);
                let mut pp: [f64; 6] = pose.try_into().ok()?;
                pp[k] += h;
                let mut pm: [f64; 6] = pose.try_into().ok()?;
                pm[k] -= h;
                if !self.view_residuals(&m0, &pp, v, &mut rp)
                    || !self.view_residuals(&m0, &pm, v, &mut rm)
                {
                    return None;
                }
                for r in 0..nr {
                    jac[r * nc + ni + k] = (rp[r] - rm[r]) / (2.0 * h);
                }
            }
            let col = |c: usize| if c < ni { c } else { off + c - ni };
            for r in 0..nr {
                let row = &jac[r * nc..(r + 1) * nc];
                for c1 in 0..nc {
                    let j1 = row[c1];
                    if j1 == 0.0 {
                        continue;
                    }
                    g[col(c1)] += j1 * r0[r];
                    for c2 in c1..nc {
                        a[(col(c1), col(c2))] += j1 * row[c2];
                    }
                }
            }
        }
        for i in 0..n {
            for j in 0..i {
                a[(i, j)] = a[(j, i)];
            }
        }
        Some((a, g))
    }
}

/// Calibrates from `views` of images `width` x `height`.
pub fn calibrate(
    views: &[View],
    width: u32,
    height: u32,
    options: &CalibrationOptions,
) -> Result<Calibration> {
    if views.is_empty() {
        return Err(Error::Geometry("no views to calibrate from".into()));
    }
    if width == 0 || height == 0 {
        return Err(Error::Geometry(format!(
            "image size {width}x{height} is empty"
        )));
    }
    for v in views {
        if v.object.len() != v.image.len() || v.object.len() < 4 {
            return Err(Error::Geometry(format!(
                "view `{}`: {} target points and {} image points (need equal counts, at least 4)",
                v.name,
                v.object.len(),
                v.image.len()
            )));
        }
        let finite = v
            .object
            .iter()
            .flatten()
            .chain(v.image.iter().flatten())
            .all(|c| c.is_finite());
        if !finite {
            return Err(Error::Geometry(format!(
                "view `{}` has non-finite coordinates",
                v.name
            )));
        }
    }
    let kind = options.model;
    let planar = views.iter().all(|v| v.object.iter().all(|p| p[2] == 0.0));
    let initial = match options.initial {
        Some(m) => m,
        None if !planar => {
            return Err(Error::Geometry(
                "non-planar target points need an initial guess of the intrinsics".into(),
            ))
        }
        None => {
            let pp = [width as f64 / 2.0 - 0.5, height as f64 / 2.0 - 0.5];
            let k = zhang_init(views, pp, options.fix_principal_point)?;
            CameraModel {
                width,
                height,
                intrinsics: k,
                distortion: Distortion::None,
            }
        }
    };
    let k0 = initial.intrinsics;
    let mut base = vec![k0.fx, k0.fy, k0.cx, k0.cy];
    let nd = kind.coefficient_count();
    let init_d = initial.distortion.coefficients();
    let same_kind = matches!(
        (kind, initial.distortion),
        (ModelKind::PlumbBob, Distortion::PlumbBob { .. })
            | (ModelKind::Rational, Distortion::Rational { .. })
            | (ModelKind::Fisheye, Distortion::Fisheye { .. })
    );
    base.extend((0..nd).map(|i| if same_kind { init_d[i] } else { 0.0 }));
    let aspect = options.fix_aspect_ratio.then(|| {
        if options.initial.is_some() {
            k0.fy / k0.fx
        } else {
            1.0
        }
    });
    if let Some(a) = aspect {
        if options.initial.is_none() {
            let f = 0.5 * (base[0] + base[1]);
            base[0] = f;
            base[1] = a * f;
        }
    }
    let mut free = vec![0];
    if aspect.is_none() {
        free.push(1);
    }
    if !options.fix_principal_point {
        free.extend([2, 3]);
    }
    let radial = options.radial_terms.unwrap_or(kind.max_radial());
    if radial > kind.max_radial() {
        return Err(Error::config(
            "radial_terms",
            format!(
                "{radial} radial terms requested; the model has {}",
                kind.max_radial()
            ),
        ));
    }
    for n in 1..=radial {
        free.push(NK + kind.radial_index(n));
    }
    for n in radial + 1..=kind.max_radial() {
        base[NK + kind.radial_index(n)] = 0.0;
    }
    if kind != ModelKind::Fisheye {
        if options.zero_tangential {
            base[NK + 2] = 0.0;
            base[NK + 3] = 0.0;
        } else {
            free.extend([NK + 2, NK + 3]);
        }
    }
    free.sort_unstable();
    let problem = Problem {
        views,
        width,
        height,
        kind,
        base,
        free,
        aspect,
    };
    let ni = problem.n_int();
    let n_points: usize = views.iter().map(|v| v.object.len()).sum();
    let n_params = ni + 6 * views.len();
    if 2 * n_points <= n_params {
        return Err(Error::Geometry(format!(
            "{n_points} points cannot determine {n_params} parameters; add views or points"
        )));
    }
    let mut x: Vec<f64> = problem.free.iter().map(|&i| problem.base[i]).collect();
    let init_model = problem.model(&problem.expand(&x));
    for v in views {
        let pose = initial_pose(&init_model, v)?;
        x.extend(pose.rvec());
        x.extend(pose.translation.iter().copied());
    }
    let (x, iterations) = levenberg_marquardt(&problem, x, options.max_iterations)?;
    let full = problem.expand(&x[..ni]);
    let model = problem.model(&full);
    let mut poses = Vec::with_capacity(views.len());
    let mut per_view_rms = Vec::with_capacity(views.len());
    let mut total = 0.0;
    let mut buf = Vec::new();
    for (vi, v) in views.iter().enumerate() {
        let p = &x[ni + 6 * vi..ni + 6 * vi + 6];
        poses.push(Pose::from_rvec([p[0], p[1], p[2]], [p[3], p[4], p[5]]));
        buf.resize(2 * v.object.len(), 0.0);
        if !problem.view_residuals(&model, p, v, &mut buf) {
            return Err(Error::Geometry(format!(
                "view `{}`: points behind the camera after refinement",
                v.name
            )));
        }
        let ss: f64 = buf.iter().map(|r| r * r).sum();
        total += ss;
        per_view_rms.push((ss / v.object.len() as f64).sqrt());
    }
    let rms = (total / n_points as f64).sqrt();
    let (a, _) = problem
        .normal_equations(&x)
        .ok_or_else(|| Error::Geometry("points stopped projecting at the solution".into()))?;
    let sigma2 = total / (2 * n_points - n_params) as f64;
    let cov = a
        .clone()
        .cholesky()
        .map(|c| c.inverse())
        .ok_or_else(|| Error::Geometry("the problem is degenerate at the solution (views too similar or too few); add views at different angles".into()))?;
    let mut std_full = vec![0.0; NK + kind.coefficient_count()];
    for (k, &i) in problem.free.iter().enumerate() {
        std_full[i] = (sigma2 * cov[(k, k)]).max(0.0).sqrt();
    }
    if let Some(a) = aspect {
        std_full[1] = a * std_full[0];
    }
    Ok(Calibration {
        model,
        rms,
        poses,
        outliers: flag_outliers(&per_view_rms),
        per_view_rms,
        std_dev: ParamStd {
            fx: std_full[0],
            fy: std_full[1],
            cx: std_full[2],
            cy: std_full[3],
            distortion: std_full[NK..].to_vec(),
        },
        iterations,
    })
}

/// A view is an outlier when its RMS exceeds the median by more than 3 robust standard
/// deviations (1.4826 MAD) and is at least twice the median: the second test keeps a set of
/// uniformly good views from flagging one that is merely slightly worse.
pub fn flag_outliers(per_view: &[f64]) -> Vec<bool> {
    if per_view.len() < 3 {
        return vec![false; per_view.len()];
    }
    let mut s = per_view.to_vec();
    s.sort_by(f64::total_cmp);
    let median = s[s.len() / 2];
    let mut dev: Vec<f64> = per_view.iter().map(|e| (e - median).abs()).collect();
    dev.sort_by(f64::total_cmp);
    let mad = 1.4826 * dev[dev.len() / 2];
    per_view
        .iter()
        .map(|&e| e > median + 3.0 * mad && e > 2.0 * median)
        .collect()
}

fn levenberg_marquardt(p: &Problem, mut x: Vec<f64>, max_iter: usize) -> Result<(Vec<f64>, usize)> {
    let mut cost = p.cost(&x).ok_or_else(|| {
        Error::Geometry("initial estimate puts target points behind the camera".into())
    })?;
    let mut lambda = 1e-3;
    let mut it = 0;
    while it < max_iter {
        it += 1;
        let Some((a, g)) = p.normal_equations(&x) else {
            break;
        };
        let mut accepted = false;
        for _ in 0..20 {
            let mut m = a.clone();
            for i in 0..m.nrows() {
                m[(i, i)] += lambda * a[(i, i)].max(1e-12);
            }
            let Some(ch) = m.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let step = ch.solve(&(-&g));
            let cand: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            match p.cost(&cand) {
                Some(c) if c < cost => {
                    let rel = (cost - c) / cost.max(1e-300);
                    let small = step.norm() < 1e-12 * (1.0 + DVector::from_column_slice(&x).norm());
                    x = cand;
                    cost = c;
                    lambda = (lambda / 3.0).max(1e-12);
                    accepted = true;
                    if rel < 1e-12 || small {
                        return Ok((x, it));
                    }
                    break;
                }
                _ => lambda *= 10.0,
            }
        }
        if !accepted {
            break;
        }
    }
    Ok((x, it))
}

/// Normalised-DLT homography from board (x, y) to pixels.
pub fn homography(object: &[[f64; 3]], image: &[[f64; 2]]) -> Result<Matrix3<f64>> {
    let n = object.len();
    if n < 4 || image.len() != n {
        return Err(Error::Geometry(
            "a homography needs at least 4 point pairs".into(),
        ));
    }
    let norm = |pts: &mut dyn Iterator<Item = [f64; 2]>| {
        let v: Vec<[f64; 2]> = pts.collect();
        let c = v.iter().fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
        let c = [c[0] / n as f64, c[1] / n as f64];
        let d = v
            .iter()
            .map(|p| (p[0] - c[0]).hypot(p[1] - c[1]))
            .sum::<f64>()
            / n as f64;
        let s = if d > 0.0 {
            std::f64::consts::SQRT_2 / d
        } else {
            1.0
        };
        Matrix3::new(s, 0.0, -s * c[0], 0.0, s, -s * c[1], 0.0, 0.0, 1.0)
    };
    let tn = norm(&mut object.iter().map(|p| [p[0], p[1]]));
    let ti = norm(&mut image.iter().copied());
    let mut a = DMatrix::<f64>::zeros(2 * n, 9);
    for k in 0..n {
        let o = tn * Vector3::new(object[k][0], object[k][1], 1.0);
        let i = ti * Vector3::new(image[k][0], image[k][1], 1.0);
        let (x, y) = (o.x, o.y);
        let (u, v) = (i.x, i.y);
        let r = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u];
        let s = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v];
        for c in 0..9 {
            a[(2 * k, c)] = r[c];
            a[(2 * k + 1, c)] = s[c];
        }
    }
    let ata = a.transpose() * &a;
    let eig = ata.symmetric_eigen();
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .ok_or_else(|| Error::Geometry("homography: empty system".into()))?;
    let h = eig.eigenvectors.column(imin);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let ti_inv = ti
        .try_inverse()
        .ok_or_else(|| Error::Geometry("homography: degenerate image points".into()))?;
    let hm = ti_inv * hn * tn;
    if !hm.iter().all(|v| v.is_finite()) || hm[(2, 2)].abs() < 1e-300 {
        return Err(Error::Geometry(
            "homography: degenerate points (collinear?)".into(),
        ));
    }
    Ok(hm / hm[(2, 2)])
}

/// Zero-skew Zhang: the image of the absolute conic from two orthogonality constraints per
/// homography. Falls back to the principal point at `pp` (solving only the focal lengths) when
/// that is requested, when there are too few views, or when the closed form is not a valid
/// camera (near-parallel views make it ill-conditioned).
fn zhang_init(views: &[View], pp: [f64; 2], fix_pp: bool) -> Result<Intrinsics> {
    let hs: Vec<Matrix3<f64>> = views
        .iter()
        .map(|v| homography(&v.object, &v.image))
        .collect::<Result<_>>()?;
    if !fix_pp && hs.len() >= 2 {
        // b = (B11, B22, B13, B23, B33) with B12 = 0.
        let vrow = |h: &Matrix3<f64>, i: usize, j: usize| {
            let (a, b) = (h.column(i), h.column(j));
            [
                a[0] * b[0],
                a[1] * b[1],
                a[2] * b[0] + a[0] * b[2],
                a[2] * b[1] + a[1] * b[2],
                a[2] * b[2],
            ]
        };
        let mut m = DMatrix::<f64>::zeros(2 * hs.len(), 5);
        for (k, h) in hs.iter().enumerate() {
            // Scale-free pixel coordinates keep the system conditioned.
            let s = 1.0 / (pp[0].max(pp[1]) + 1.0);
            let t = Matrix3::new(s, 0.0, 0.0, 0.0, s, 0.0, 0.0, 0.0, 1.0) * h;
            let v12 = vrow(&t, 0, 1);
            let v11 = vrow(&t, 0, 0);
            let v22 = vrow(&t, 1, 1);
            for c in 0..5 {
                m[(2 * k, c)] = v12[c];
                m[(2 * k + 1, c)] = v11[c] - v22[c];
            }
        }
        let eig = (m.transpose() * &m).symmetric_eigen();
        if let Some((imin, _)) = eig
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
        {
            let b = eig.eigenvectors.column(imin);
            let sgn = if b[0] < 0.0 { -1.0 } else { 1.0 };
            let (b11, b22, b13, b23, b33) =
                (sgn * b[0], sgn * b[1], sgn * b[2], sgn * b[3], sgn * b[4]);
            let scale = pp[0].max(pp[1]) + 1.0;
            if b11 > 0.0 && b22 > 0.0 {
                let u0 = -b13 / b11;
                let v0 = -b23 / b22;
                let lam = b33 - (b13 * b13 / b11 + b23 * b23 / b22);
                if lam > 0.0 {
                    let fx = (lam / b11).sqrt() * scale;
                    let fy = (lam / b22).sqrt() * scale;
                    let (cx, cy) = (u0 * scale, v0 * scale);
                    let plausible = fx.is_finite()
                        && fy.is_finite()
                        && (fx / fy - 1.0).abs() < 0.5
                        && (cx - pp[0]).abs() < 0.4 * (2.0 * pp[0] + 1.0)
                        && (cy - pp[1]).abs() < 0.4 * (2.0 * pp[1] + 1.0);
                    if plausible {
                        return Ok(Intrinsics {
                            fx,
                            fy,
                            cx,
                            cy,
                            skew: 0.0,
                        });
                    }
                }
            }
        }
    }
    // Principal point known: with H' = T H (T moves pp to the origin), h1' and h2' are
    // orthogonal and equal in length under diag(1/fx^2, 1/fy^2, 1).
    let t = Matrix3::new(1.0, 0.0, -pp[0], 0.0, 1.0, -pp[1], 0.0, 0.0, 1.0);
    let mut m = DMatrix::<f64>::zeros(2 * hs.len(), 2);
    let mut rhs = DVector::<f64>::zeros(2 * hs.len());
    for (k, h) in hs.iter().enumerate() {
        let hp = t * h;
        let (a, b) = (hp.column(0), hp.column(1));
        m[(2 * k, 0)] = a[0] * b[0];
        m[(2 * k, 1)] = a[1] * b[1];
        rhs[2 * k] = -a[2] * b[2];
        m[(2 * k + 1, 0)] = a[0] * a[0] - b[0] * b[0];
        m[(2 * k + 1, 1)] = a[1] * a[1] - b[1] * b[1];
        rhs[2 * k + 1] = -(a[2] * a[2] - b[2] * b[2]);
    }
    let sol = (m.transpose() * &m)
        .try_inverse()
        .map(|inv| inv * m.transpose() * rhs);
    let f =
        match sol {
            Some(s) if s[0] > 0.0 && s[1] > 0.0 => (1.0 / s[0].sqrt(), 1.0 / s[1].sqrt()),
            Some(s) if s[0] + s[1] > 0.0 => {
                let f = 1.0 / (0.5 * (s[0] + s[1])).sqrt();
                (f, f)
            }
            _ => return Err(Error::Geometry(
                "cannot initialise the focal length: the views are fronto-parallel or degenerate; \
                 tilt the board in some views"
                    .into(),
            )),
        };
    Ok(Intrinsics {
        fx: f.0,
        fy: f.1,
        cx: pp[0],
        cy: pp[1],
        skew: 0.0,
    })
}

/// Pose of one view from its homography (planar target) or a DLT (non-planar), in normalised
/// coordinates undistorted through `model`.
pub fn initial_pose(model: &CameraModel, v: &View) -> Result<Pose> {
    let mut norm = Vec::with_capacity(v.image.len());
    for p in &v.image {
        let n = model
            .pixel_to_normalized(*p)
            .map_err(|e| Error::Geometry(format!("view `{}`: {e}", v.name)))?;
        norm.push(n);
    }
    let planar = v.object.iter().all(|p| p[2] == 0.0);
    let (r, t) = if planar {
        let h = homography(&v.object, &norm)?;
        let (h1, h2, h3) = (
            h.column(0).into_owned(),
            h.column(1).into_owned(),
            h.column(2).into_owned(),
        );
        let mut s = 2.0 / (h1.norm() + h2.norm());
        if h3.z * s < 0.0 {
            s = -s;
        }
        let r1 = h1 * s;
        let r2 = h2 * s;
        let r3 = r1.cross(&r2);
        (Matrix3::from_columns(&[r1, r2, r3]), h3 * s)
    } else {
        dlt_pose(&v.object, &norm).ok_or_else(|| {
            Error::Geometry(format!(
                "view `{}`: cannot estimate a pose (need 6+ non-coplanar points)",
                v.name
            ))
        })?
    };
    let svd = r.svd(true, true);
    let (u, vt) = (
        svd.u.ok_or_else(|| Error::Geometry("SVD failed".into()))?,
        svd.v_t
            .ok_or_else(|| Error::Geometry("SVD failed".into()))?,
    );
    let mut rot = u * vt;
    if rot.determinant() < 0.0 {
        rot = -rot;
    }
    let rm: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| rot[(i, j)]));
    Pose::from_matrix(&rm, [t.x, t.y, t.z])
}

/// [R | t] up to scale from 3D -> normalised correspondences.
fn dlt_pose(obj: &[[f64; 3]], img: &[[f64; 2]]) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let n = obj.len();
    if n < 6 {
        return None;
    }
    let mut a = DMatrix::<f64>::zeros(2 * n, 12);
    for k in 0..n {
        let [x, y, z] = obj[k];
        let [u, v] = img[k];
        let p = [x, y, z, 1.0];
        for c in 0..4 {
            a[(2 * k, c)] = p[c];
            a[(2 * k, 8 + c)] = -u * p[c];
            a[(2 * k + 1, 4 + c)] = p[c];
            a[(2 * k + 1, 8 + c)] = -v * p[c];
        }
    }
    let eig = (a.transpose() * &a).symmetric_eigen();
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let h = eig.eigenvectors.column(imin);
    let r = Matrix3::new(h[0], h[1], h[2], h[4], h[5], h[6], h[8], h[9], h[10]);
    let mut t = Vector3::new(h[3], h[7], h[11]);
    let det = r.determinant();
    if det.abs() < 1e-300 {
        return None;
    }
    let mut s = 1.0 / det.abs().cbrt();
    // The scene must be in front: depth of the centroid positive.
    let c = obj
        .iter()
        .fold([0.0; 3], |a, p| [a[0] + p[0], a[1] + p[1], a[2] + p[2]]);
    let c = Vector3::new(c[0], c[1], c[2]) / n as f64;
    if (r * c + t).z * s < 0.0 {
        s = -s;
    }
    t *= s;
    Some((r * s, t))
}
