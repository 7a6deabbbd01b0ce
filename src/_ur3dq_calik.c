/* _ur3dq_calik: the compiled kernel of ur3dq's calibrated inverse kinematics (issue 14).
 *
 * One job: for each flange pose (8 dual-quaternion coefficients) and each of the 8 branches of
 * ur3dq.kinematics.ik_batch, the nominal closed-form seed (the regular case of _ik_core), the early
 * unreachable verdict, the fallback seeds of ur3dq.calibrated._FALLBACKS, Newton steps on the calibrated
 * product of exponentials (re-anchored axes, links and M of calibrated._Chain), and where Newton fails
 * what calibrated._ik_batch_numpy does next: the robust damped path (_refine), the singular-family
 * restarts, the wrist-flip retry, the polish (_finish), the last-resort seeds (_last_resort), valley
 * tracing (_traced) and _place_exact; and the acceptance of calibrated.py (FK reproduces the pose to
 * ACCURACY, the configuration is the seed's: _branch_kept and _layout_ok).  Before any of it, a branch
 * the nominal model misses is declared unreachable at once where the calibrated chain's exact elbow
 * geometry (calibrated_kernel.elbow_geometry) or the first-order bound of its deviation shows it is.  Where the numpy path would
 * decide otherwise (a pose within REGULAR_MARGIN of a nominal domain limit, a seed numpy verifies by its
 * FK, a polish at a singular Jacobian) the pose is reported as HANDOFF and solved by the numpy path.  A
 * batch runs on several threads (poses are independent).
 * ur3dq/calibrated_kernel.py is the Python side and documents the parameter vector.
 *
 * No numpy C API: contiguous float64 buffers in, caller-allocated buffers out.
 */
#define PY_SSIZE_T_CLEAN
#define _GNU_SOURCE
#include <Python.h>
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* the parameter vector (built by ur3dq/calibrated_kernel.py: keep both in step) */
enum {
    P_OMEGA = 0,       /* 18: joint axes at the zero pose, base frame */
    P_LINK = 18,       /* 18: re-anchored links */
    P_MROT = 36,       /* 4: zero-pose flange rotation */
    P_D1 = 40, P_A2, P_A3, P_D4, P_D5, P_D6,    /* nominal geometry (m) */
    P_S, P_D, P_S2, P_D2, P_E0, P_SK, P_A2K, P_A3S,
    P_MARGIN,          /* m: within this of a nominal domain limit the pose is special (handoff) */
    P_REACH,           /* m */
    P_DELTA_P,         /* m: bound of |t_cal(q) - t_nom(q)| over all q */
    P_DELTA_Q,         /* bound of the quaternion distance |r_cal(q) -+ r_nom(q)| over all q */
    P_VERDICT,         /* safety factor of the early verdict */
    P_STOP, P_ACCURACY, P_BAND,
    P_MAX_STEPS,       /* Newton steps at most */
    P_JAC_EVERY,       /* Jacobian refreshed every this many steps (1: Newton; more: chord) */
    P_LANES,           /* 4: Newton and the robust path on four at once (refine_lanes, lm_lanes); 1: one at a time */
    P_NEAR2,           /* (sin θ5 / 2)^2 below this: the special wrist cases of the nominal solver */
    /* the robust damped path (calibrated._refine) and the decisions after it (calibrated._ik_batch_numpy) */
    P_LM_ITER,         /* MAX_ITERATIONS */
    P_MU_FIRST, P_MU_UP, P_MU_DOWN,
    P_STALL_EVERY, P_STALL_RATIO,
    P_POLISH_RES,      /* _POLISH_RESIDUAL */
    P_TRACE_RES,       /* _TRACE_RESIDUAL */
    P_SNAP_ITER,       /* fixed-point iterations of _snapped_poses */
    P_FAMILY,          /* _FAMILY_SAMPLES: members of the singular family a failed near-singular branch restarts from */
    P_POLISH_STEPS,    /* min(_POLISH_STEPS, MAX_ITERATIONS) */
    /* valley tracing (calibrated._traced) */
    P_TRACE_STEPS,     /* _TRACE_STEPS: held-joint steps per turn */
    P_TRACE_INNER,     /* _TRACE_INNER: LM iterations on the other five joints per step */
    P_TRACE_ROOT,      /* _TRACE_ROOT: root-bracketing iterations */
    P_WRIST_NEAR,      /* _WRIST_NEAR: |sin θ5| below this, the traced joint is θ6 */
    P_TRACE_POLISH,    /* _POLISH_STEPS: the polish of the traced candidates */
    /* the singular wrist of the nominal closed form (kinematics._branch_general, singular case) */
    P_TOL,             /* m: DOMAIN_TOLERANCE × reach */
    P_MERGE,           /* m: MERGE_TOLERANCE × reach */
    P_A2A3_2,          /* 2 a2 a3 (signed) */
    P_WSING,           /* WRIST_SINGULAR */
    P_NSING,           /* NEAR_SINGULAR */
    P_FALLBACK_TOL,    /* FALLBACK_TOLERANCE: a near-singular family member must reproduce its pose to this */
    /* the exact elbow verdict (calibrated_kernel.elbow_geometry, in its _GEOMETRY_LAYOUT order) */
    P_GEO_C1,                      /* 3: the foot on A1 of the common normal of A1 and A2 */
    P_GEO_W1 = P_GEO_C1 + 3,       /* 3: ω1 */
    P_GEO_W2 = P_GEO_W1 + 3,       /* 3: ω2 */
    P_GEO_W12 = P_GEO_W2 + 3,      /* ω1·ω2 */
    P_GEO_W1X2,                    /* 3: ω1 × ω2 */
    P_GEO_G5LO = P_GEO_W1X2 + 3, P_GEO_G5HI, P_GEO_GLO, P_GEO_GHI, P_GEO_HLO, P_GEO_HHI,
    P_GEO_Z,                       /* 3: Z (on A6 nearest A5), flange coordinates */
    P_GEO_XC = P_GEO_Z + 3,        /* 3: the centre of the circle of X(θ6), flange coordinates */
    P_GEO_A = P_GEO_XC + 3,        /* 3, 3: its unit radii a, b (X = xc + rho6 (a cos θ6 − b sin θ6)) */
    P_GEO_B = P_GEO_A + 3,
    P_GEO_RHO6 = P_GEO_B + 3,
    P_NOM,             /* 40: the nominal re-anchored chain, laid out as P_OMEGA, P_LINK, P_MROT */
    P_NOM_END = P_NOM + 40 - 1,
    P_NFALL,           /* number of fallbacks that follow */
    P_FALL             /* pairs (kind 0 scale / 1 push / 2 snap, value) */
};
#define P_MIN (P_FALL)

/* status of a branch */
#define ST_VALID 0
#define ST_NONE 1      /* no solution: no seed, or the refinements failed (or no finite pose) */
#define ST_HANDOFF 2   /* the numpy path decides (the whole pose is handed off) */
#define ST_VERDICT 3   /* no solution: declared unreachable early (the bound of the deviation from nominal) */

static const double PI_ = 3.14159265358979323846;
static const double TWO_PI_ = 6.28318530717958647692;
static const double H_ = 0.70710678118654752440;

static inline double wrapa(double x) { return x - TWO_PI_ * nearbyint(x * (1.0 / TWO_PI_)); }

static inline void rotv(const double r[4], double vx, double vy, double vz, double out[3])
{
    /* v + 2w(u×v) + 2u×(u×v) */
    double cx = r[2] * vz - r[3] * vy, cy = r[3] * vx - r[1] * vz, cz = r[1] * vy - r[2] * vx;
    double cx2 = r[2] * cz - r[3] * cy, cy2 = r[3] * cx - r[1] * cz, cz2 = r[1] * cy - r[2] * cx;
    out[0] = vx + 2.0 * (r[0] * cx + cx2);
    out[1] = vy + 2.0 * (r[0] * cy + cy2);
    out[2] = vz + 2.0 * (r[0] * cz + cz2);
}

static inline void qmul(const double a[4], const double b[4], double o[4])
{
    double w = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
    double x = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
    double y = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
    double z = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
    o[0] = w; o[1] = x; o[2] = y; o[3] = z;
}

/* where the product of exponentials passes each joint: the rotation before joint i (rr[i]) and the point on
 * its axis (pt[i], the translation so far); what the Jacobian is made of */
typedef struct {
    double rr[6][4], pt[6][3];
} frames_t;

/* The product of exponentials (calibrated._poe), written once for the scalar (T double) and the four-lane
 * (T v4) types: from the half-angle cosines hc and sines hs of the joints the flange rotation r and
 * translation t, and, when FRAMES, where the product passes each joint: the rotation before it (RR[i]) and
 * the point on its axis (PT[i], the translation so far), what the Jacobian is made of.  QMUL multiplies two
 * of the type's quaternions, QMULC one by a constant quaternion, ROTV turns a constant vector. */
#define POE_BODY(T, QMUL, QMULC, ROTV, P, hc, hs, r, t, RR, PT, FRAMES) do {            \
        const double *om_ = (P) + P_OMEGA, *ln_ = (P) + P_LINK;                         \
        T s_ = (hs)[0], c_ = (hc)[0], u_[3];                                            \
        T rr_[4] = {c_, s_ * om_[0], s_ * om_[1], s_ * om_[2]};                         \
        ROTV(rr_, ln_[0], ln_[1], ln_[2], t);                                           \
        for (int i_ = 1; i_ < 6; i_++) {                                                \
            const double *w_ = om_ + 3 * i_, *l_ = ln_ + 3 * i_;                        \
            if (FRAMES) {                                                               \
                for (int k_ = 0; k_ < 4; k_++) (RR)[i_][k_] = rr_[k_];                  \
                for (int k_ = 0; k_ < 3; k_++) (PT)[i_][k_] = (t)[k_];                  \
            }                                                                           \
            s_ = (hs)[i_];                                                              \
            c_ = (hc)[i_];                                                              \
            T b_[4] = {c_, s_ * w_[0], s_ * w_[1], s_ * w_[2]};                         \
            QMUL(rr_, b_, rr_);                                                         \
            if (l_[0] != 0.0 || l_[1] != 0.0 || l_[2] != 0.0) {                         \
                ROTV(rr_, l_[0], l_[1], l_[2], u_);                                     \
                (t)[0] += u_[0]; (t)[1] += u_[1]; (t)[2] += u_[2];                      \
            }                                                                           \
        }                                                                               \
        QMULC(rr_, (P) + P_MROT, r);                                                    \
    } while (0)

/* product of exponentials (calibrated._poe) from the half-angle cosines hc and sines hs of the joints:
 * flange rotation r, translation t; with f, where it passes each joint (for jacobian()) */
static void poe_fr(const double *P, const double hc[6], const double hs[6], double r[4], double t[3], frames_t *f)
{
    POE_BODY(double, qmul, qmul, rotv, P, hc, hs, r, t, f->rr, f->pt, f != NULL);
}

/* The spatial Jacobian (rows position then rotation, J[row * 6 + joint]) at flange translation t from the
 * frames of poe_fr (RR, PT), written once for the scalar (T double) and the four-lane (T v4) types: joint 1's
 * axis is ω1 itself (AXIS1(k) its component k as a T); the others' ROTV(RR[i], ω_i).  (t − 0.0: the same
 * operations as the rows of the other joints.) */
#define JACOBIAN_BODY(T, ROTV, AXIS1, P, RR, PT, t, J) do {                             \
        const double *om_ = (P) + P_OMEGA;                                              \
        for (int i_ = 0; i_ < 6; i_++) {                                                \
            T a_[3], px_, py_, pz_;                                                     \
            if (i_ == 0) {                                                              \
                a_[0] = AXIS1(0); a_[1] = AXIS1(1); a_[2] = AXIS1(2);                   \
                px_ = (t)[0] - 0.0; py_ = (t)[1] - 0.0; pz_ = (t)[2] - 0.0;             \
            } else {                                                                    \
                ROTV((RR)[i_], om_[3 * i_], om_[3 * i_ + 1], om_[3 * i_ + 2], a_);      \
                px_ = (t)[0] - (PT)[i_][0]; py_ = (t)[1] - (PT)[i_][1]; pz_ = (t)[2] - (PT)[i_][2]; \
            }                                                                           \
            T wx_ = a_[0], wy_ = a_[1], wz_ = a_[2];                                    \
            (J)[0 * 6 + i_] = wy_ * pz_ - wz_ * py_;                                    \
            (J)[1 * 6 + i_] = wz_ * px_ - wx_ * pz_;                                    \
            (J)[2 * 6 + i_] = wx_ * py_ - wy_ * px_;                                    \
            (J)[3 * 6 + i_] = wx_;                                                      \
            (J)[4 * 6 + i_] = wy_;                                                      \
            (J)[5 * 6 + i_] = wz_;                                                      \
        }                                                                               \
    } while (0)

#define AXIS1_SCALAR(k) (om_[k])

static void jacobian(const double *P, const frames_t *f, const double t[3], double *J)
{
    JACOBIAN_BODY(double, rotv, AXIS1_SCALAR, P, f->rr, f->pt, t, J);
}

/* poe_fr, and with J the Jacobian */
static void poe_cs(const double *P, const double hc[6], const double hs[6], double r[4], double t[3], double *J)
{
    if (!J) { poe_fr(P, hc, hs, r, t, NULL); return; }
    frames_t f;
    poe_fr(P, hc, hs, r, t, &f);
    jacobian(P, &f, t, J);
}

/* sin and cos of x by a reduction to |r| ≤ π/4 (x − k π/2, π/2 in two parts: exact for |k| < 2^20) and
 * Taylor polynomials to r^15 and r^16 (truncation below 6e-17 relative): within 1 ulp of libm's (20
 * million arguments in [−20, 20], a seventh of them scaled by 1e-6).  Pure arithmetic, so that sincos4
 * below, the same operations on four lanes, gives the same bits.  STEP_SIN, STEP_COS: the short series of
 * a Newton step's half angle |x| < 0.03 (to x^9 and x^8: truncation below 1e-22), Horner in x² with the
 * coefficients as constants (multiplications only: a division each costs as much). */
#define PIO2_1 1.57079632673412561417e+00    /* the first 33 bits of π/2 */
#define PIO2_1T 6.07710050650619224932e-11   /* π/2 − PIO2_1 */
#define ROUND_MAGIC 6755399441055744.0       /* 1.5 × 2^52: x + it − it rounds x to an integer (|x| < 2^51) */
#define SIN_POLY(r, r2) ((r) + (r) * (r2) * (-1.0 / 6.0 + (r2) * (1.0 / 120.0 + (r2) * (-1.0 / 5040.0 + (r2) * (1.0 / 362880.0 \
    + (r2) * (-1.0 / 39916800.0 + (r2) * (1.0 / 6227020800.0 + (r2) * (-1.0 / 1307674368000.0))))))))
#define STEP_SIN(x, x2) ((x) + (x) * (x2) * (-1.0 / 6.0 + (x2) * (1.0 / 120.0 + (x2) * (-1.0 / 5040.0 \
    + (x2) * (1.0 / 362880.0)))))
#define STEP_COS(x2) (1.0 + (x2) * (-0.5 + (x2) * (1.0 / 24.0 + (x2) * (-1.0 / 720.0 + (x2) * (1.0 / 40320.0)))))
#define COS_POLY(r2) (1.0 + (r2) * (-0.5 + (r2) * (1.0 / 24.0 + (r2) * (-1.0 / 720.0 + (r2) * (1.0 / 40320.0 \
    + (r2) * (-1.0 / 3628800.0 + (r2) * (1.0 / 479001600.0 + (r2) * (-1.0 / 87178291200.0 \
    + (r2) * (1.0 / 20922789888000.0)))))))))

static inline void sincos_poly(double x, double *s, double *c)
{
    if (!(fabs(x) < 1e6)) { sincos(x, s, c); return; }     /* (not finite, or far: libm) */
    double kd = (x * (2.0 / PI_) + ROUND_MAGIC) - ROUND_MAGIC;
    double r = (x - kd * PIO2_1) - kd * PIO2_1T, r2 = r * r;
    double sr = SIN_POLY(r, r2), cr = COS_POLY(r2);
    long long n = (long long)kd;
    double so = (n & 1) ? cr : sr, co = (n & 1) ? sr : cr;
    *s = (n & 2) ? -so : so;
    *c = ((n + 1) & 2) ? -co : co;
}

/* the half-angle cosines and sines of q */
static inline void halves(const double q[6], double hc[6], double hs[6])
{
    for (int i = 0; i < 6; i++) sincos_poly(0.5 * q[i], &hs[i], &hc[i]);
}

/* the half angles turned on by dq/2 (angle addition; a short Taylor series for the small steps of Newton) */
static inline void halves_step(const double dq[6], double hc[6], double hs[6])
{
    for (int i = 0; i < 6; i++) {
        double x = 0.5 * dq[i], sx, cx;
        if (fabs(x) < 0.03) {
            double x2 = x * x;
            sx = STEP_SIN(x, x2);
            cx = STEP_COS(x2);
        } else {
            sincos_poly(x, &sx, &cx);
        }
        double c = hc[i], s = hs[i];
        hc[i] = c * cx - s * sx;
        hs[i] = s * cx + c * sx;
    }
}

/* The rotation error rt ⊗ r* (ew, ex, ey, ez, declared here) of the target rt and the rotation r (T[4]),
 * and the 6-vector error e from it (position, rotation vector: scale × (ex, ey, ez)), written once for the
 * scalar (T double) and the four-lane (T v4) types; and p(x²) of 2 atan(x) = 2 x p(x²)
 * to x^11 (the seeds' errors are ~1e-3 rad; for x < 0.02 the error, below x^13 / 13, is below 1e-23). */
#define ERROR_ROTATION(T, rt, r)                                                        \
    double aw = (rt)[0], ax = (rt)[1], ay = (rt)[2], az = (rt)[3];                      \
    T bw = (r)[0], bx = (r)[1], by = (r)[2], bz = (r)[3];                               \
    T ew = aw * bw + ax * bx + ay * by + az * bz;                                       \
    T ex = -aw * bx + ax * bw - ay * bz + az * by;                                      \
    T ey = -aw * by + ax * bz + ay * bw - az * bx;                                      \
    T ez = -aw * bz - ax * by + ay * bx + az * bw
#define ERROR_VECTOR(e, tt, t, scale) do {                                              \
        (e)[0] = (tt)[0] - (t)[0];                                                      \
        (e)[1] = (tt)[1] - (t)[1];                                                      \
        (e)[2] = (tt)[2] - (t)[2];                                                      \
        (e)[3] = (scale) * ex;                                                          \
        (e)[4] = (scale) * ey;                                                          \
        (e)[5] = (scale) * ez;                                                          \
    } while (0)
#define ATAN_SERIES(x2) (1.0 + (x2) * (-1.0 / 3.0 + (x2) * (0.2 + (x2) * (-1.0 / 7.0 + (x2) * (1.0 / 9.0 \
    + (x2) * (-1.0 / 11.0))))))

/* calibrated._error: the 6-vector error (position, rotation vector of rt ⊗ r*) and its size */
static double pose_err(const double rt[4], const double tt[3], const double r[4], const double t[3], double e[6])
{
    ERROR_ROTATION(double, rt, r);
    double sgn = ew < 0.0 ? -1.0 : 1.0;
    double vn2 = ex * ex + ey * ey + ez * ez, vn = sqrt(vn2);
    double aw_ = fabs(ew), ang, scale;
    if (vn2 < 4e-4 * (aw_ * aw_)) {
        /* (x = vn / |ew| < 0.02) scale = ang / vn = 2 p(x²) / |ew| needs one division and not vn (its
         * square root runs beside) */
        double ia = 1.0 / aw_, x2 = vn2 * ia * ia;
        double pz = ATAN_SERIES(x2);
        scale = 2.0 * pz * ia;
        ang = scale * vn;
    } else {
        ang = 2.0 * atan2(vn, aw_);
        scale = vn > 1e-300 ? ang / vn : 2.0;
    }
    scale *= sgn;
    ERROR_VECTOR(e, tt, t, scale);
    double dp = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
    double sz = dp > ang ? dp : ang;
    return sz == sz ? sz : INFINITY;
}

/* the loops of the 6×6 solves fully unrolled (constant trip counts once k is known; the same operations
 * in the same order) */
#define UNROLL _Pragma("GCC unroll 8")

/* LU with partial pivoting of a 6×6 (row-major, in place); 0 when singular */
static int lu6(double *A, int piv[6])
{
    UNROLL for (int k = 0; k < 6; k++) {
        int p = k;
        double m = fabs(A[k * 6 + k]);
        UNROLL for (int i = k + 1; i < 6; i++) {
            double v = fabs(A[i * 6 + k]);
            if (v > m) { m = v; p = i; }
        }
        if (!(m > 1e-300)) return 0;
        piv[k] = p;
        if (p != k) {
            UNROLL for (int j = 0; j < 6; j++) { double tmp = A[k * 6 + j]; A[k * 6 + j] = A[p * 6 + j]; A[p * 6 + j] = tmp; }
        }
        double inv = 1.0 / A[k * 6 + k];
        UNROLL for (int i = k + 1; i < 6; i++) {
            double f = A[i * 6 + k] * inv;
            A[i * 6 + k] = f;
            UNROLL for (int j = k + 1; j < 6; j++) A[i * 6 + j] -= f * A[k * 6 + j];
        }
    }
    return 1;
}

static void lu6_solve(const double *A, const int piv[6], double b[6])
{
    UNROLL for (int k = 0; k < 6; k++) {
        if (piv[k] != k) { double tmp = b[k]; b[k] = b[piv[k]]; b[piv[k]] = tmp; }
    }
    UNROLL for (int i = 1; i < 6; i++)
        UNROLL for (int k = 0; k < i; k++) b[i] -= A[i * 6 + k] * b[k];
    UNROLL for (int i = 5; i >= 0; i--) {
        UNROLL for (int k = i + 1; k < 6; k++) b[i] -= A[i * 6 + k] * b[k];
        b[i] /= A[i * 6 + i];
    }
}

/* The steps of solve6 that do not depend on the pivot's row, written once for the scalar (T double) and
 * the four-lane (T v4) types: below pivot k of the augmented M (6 × 7, the right-hand side appended), the
 * rows eliminated (inv[k] the pivot's reciprocal); and the back-substitution into b, by those reciprocals
 * (no division on this serial path). */
#define ELIMINATE_BELOW(T, M, inv, k) do {                                          \
        (inv)[k] = 1.0 / (M)[k][k];                                                 \
        UNROLL for (int i_ = (k) + 1; i_ < 6; i_++) {                               \
            T f_ = (M)[i_][k] * (inv)[k];                                           \
            UNROLL for (int j_ = (k) + 1; j_ < 7; j_++) (M)[i_][j_] -= f_ * (M)[k][j_]; \
        }                                                                           \
    } while (0)

#define BACK_SUBSTITUTE(T, M, inv, b) do {                                          \
        UNROLL for (int i_ = 5; i_ >= 0; i_--) {                                    \
            T s_ = (M)[i_][6];                                                      \
            UNROLL for (int k_ = i_ + 1; k_ < 6; k_++) s_ -= (M)[i_][k_] * (b)[k_];  \
            (b)[i_] = s_ * (inv)[i_];                                               \
        }                                                                           \
    } while (0)

/* A x = b for one right-hand side (b overwritten with x; A kept): lu6 and lu6_solve in one pass over the
 * rows with b appended, the same operations in the same order (the same pivots: the first largest), the
 * pivot chosen and the rows swapped without branches; 0 when singular */
static int solve6(const double *A, double b[6])
{
    double M[6][8], inv[6];
    UNROLL for (int i = 0; i < 6; i++) {
        UNROLL for (int j = 0; j < 6; j++) M[i][j] = A[i * 6 + j];
        M[i][6] = b[i];
    }
    UNROLL for (int k = 0; k < 6; k++) {
        int p = k;
        double m = fabs(M[k][k]);
        UNROLL for (int i = k + 1; i < 6; i++) {
            double v = fabs(M[i][k]);
            int gt = v > m;
            m = gt ? v : m;
            p = gt ? i : p;
        }
        if (!(m > 1e-300)) return 0;
        UNROLL for (int j = k; j < 7; j++) { double t = M[k][j]; M[k][j] = M[p][j]; M[p][j] = t; }
        ELIMINATE_BELOW(double, M, inv, k);
    }
    BACK_SUBSTITUTE(double, M, inv, b);
    return 1;
}

/* ---- the nominal closed form, regular case (kinematics._ik_core) ---- */

typedef struct {
    int status[8];      /* ST_VALID: seed in q; ST_NONE: nominally unreachable (viol); ST_HANDOFF: special */
    double q[8][6];
    double viol[8];     /* metres beyond the nominal domain (far, near or cylinder) */
    double sin5[2];     /* |sin θ5| of each θ1 root */
    double sw[2];       /* |sw|: horizontal distance of the wrist point in the arm plane */
    int cylinder;       /* the wrist point is inside the shoulder cylinder (every branch ST_NONE) */
    int regular[2];     /* θ1 root away from the singular wrist: t1 and t6 below are its closed form's */
    double t1[2], t6[2];    /* θ1 of each root, θ6 of its θ5 ≥ 0 branch (the other: θ6 ± π) */
} nominal_t;

/* ---- the singular wrist (kinematics._wrist_halves, _feasible_arcs, _nearest_on_arcs, _planar, _arm,
 * _family and the singular case of _branch_general, with the reference θ6 or none) ---- */

static void wrist_halves(const double r[4], double c1, double s1, double *Pw, double *Mm, double *sB2, double *cB2)
{
    double qw = H_ * (r[0] + r[1]), qx = H_ * (r[1] - r[0]), qy = H_ * (r[2] - r[3]), qz = H_ * (r[2] + r[3]);
    double ch, sh;
    if (c1 >= 0.0) { ch = sqrt(0.5 * (1.0 + c1)); sh = 0.5 * s1 / ch; }
    else { sh = sqrt(0.5 * (1.0 - c1)); ch = 0.5 * s1 / sh; }
    double uw = ch * qw + sh * qz, ux = ch * qx + sh * qy, uy = ch * qy - sh * qx, uz = ch * qz - sh * qw;
    *Pw = atan2(-uy, uw);
    *Mm = atan2(ux, -uz);
    *sB2 = ux * ux + uz * uz;
    *cB2 = uw * uw + uy * uy;
}

static inline double pymod(double x, double m)   /* Python's x % m for m > 0: in [0, m) */
{
    double r = fmod(x, m);
    if (r != 0.0) { if (r < 0.0) r += m; }
    else r = 0.0;
    return r;
}

/* the θ234 arcs (lo, hi) of the planar 3R arm reaching (vx, vz); returns their number, 0 when none */
static int feasible_arcs(const double *P, double vx, double vz, double arcs[2][2])
{
    double R = hypot(vx, vz), d5 = P[P_D5], S = P[P_S], D = P[P_D], tol = P[P_TOL];
    if (fabs(R - d5) > S + tol || R + d5 < D - tol) return 0;
    if (R == 0.0) { arcs[0][0] = -PI_; arcs[0][1] = PI_; return 1; }
    double psi = atan2(vz, vx), k = 2.0 * d5 * R;
    double s_lo = (R * R + d5 * d5 - P[P_S2]) / k, s_hi = (R * R + d5 * d5 - P[P_D2]) / k;
    double lo = asin(fmax(-1.0, fmin(1.0, s_lo))), hi = asin(fmax(-1.0, fmin(1.0, s_hi)));
    int n;
    if (s_hi >= 1.0) { arcs[0][0] = lo; arcs[0][1] = PI_ - lo; n = 1; }
    else if (s_lo <= -1.0) { arcs[0][0] = PI_ - hi; arcs[0][1] = TWO_PI_ + hi; n = 1; }
    else { arcs[0][0] = lo; arcs[0][1] = hi; arcs[1][0] = PI_ - hi; arcs[1][1] = PI_ - lo; n = 2; }
    for (int i = 0; i < n; i++) { arcs[i][0] += psi; arcs[i][1] += psi; }
    return n;
}

static double nearest_on_arcs(double x, const double arcs[2][2], int n)
{
    double best = x, best_d = INFINITY;
    for (int i = 0; i < n; i++) {
        double lo = arcs[i][0], hi = arcs[i][1];
        double y = lo + pymod(x - lo, TWO_PI_);
        if (y <= hi) return x;
        double d_hi = y - hi, d_lo = lo + TWO_PI_ - y;
        if (d_hi < best_d) { best_d = d_hi; best = x - d_hi; }
        if (d_lo < best_d) { best_d = d_lo; best = x + d_lo; }
    }
    return best;
}

/* kinematics._planar: the planar 2R part for θ234; 0 when out of the elbow's range (by more than the
 * domain tolerance); *clamped when inside it only thanks to that tolerance */
static int planar(const double *P, double vx, double vz, double t234, double pl[4], int *clamped)
{
    double x4 = vx - P[P_D5] * sin(t234), z4 = vz + P[P_D5] * cos(t234), L2 = x4 * x4 + z4 * z4, L = sqrt(L2);
    double S = P[P_S], D = P[P_D], merge = P[P_MERGE];
    if (L > S + P[P_TOL] || L < D - P[P_TOL]) return 0;
    double one_minus = (P[P_S2] - L2) / P[P_A2A3_2], one_plus = (L2 - P[P_D2]) / P[P_A2A3_2];
    *clamped = L - S > merge || D - L > merge;
    if (S - L <= merge) one_minus = 0.0;
    if (L - D <= merge) one_plus = 0.0;
    pl[0] = (one_plus - one_minus) * 0.5;     /* c3 */
    pl[1] = sqrt(one_minus * one_plus);       /* s3 */
    pl[2] = x4;
    pl[3] = z4;
    return 1;
}

/* kinematics._arm: the two θ3 branches (qa: θ3 ≥ 0, qb) for one (θ1, θ234, θ5, θ6) */
static void arm(const double *P, double t1, double t234, double t5, double t6, const double pl[4], double qa[6],
                double qb[6])
{
    double c3 = pl[0], s3 = pl[1], phi4 = atan2(pl[3], pl[2]), a2 = P[P_A2], a3 = P[P_A3];
    for (int k = 0; k < 2; k++) {
        double s3i = k ? -s3 : s3, *q = k ? qb : qa;
        double t3 = atan2(s3i, c3), t2 = wrapa(phi4 - atan2(a3 * s3i, a2 + a3 * c3));
        q[0] = t1; q[1] = t2; q[2] = t3; q[3] = wrapa(t234 - t2 - t3); q[4] = t5; q[5] = t6;
    }
}

/* kinematics._family: the singular-family member with θ234 on the feasible arcs, θ6 nearest t6w; 0 when none
 * (*clamped: the 3R arm reaches it only thanks to the domain tolerance) */
static int family(const double *P, double vx, double vz, double fixed, double t6w, int near_zero, double *t234,
                  double *t6, double pl[4], int *clamped)
{
    double arcs[2][2];
    int n = feasible_arcs(P, vx, vz, arcs);
    if (!n) return 0;
    double want = near_zero ? fixed - t6w : fixed + t6w;
    *t234 = nearest_on_arcs(want, arcs, n);
    *t6 = near_zero ? t6w - (*t234 - want) : t6w + (*t234 - want);
    return planar(P, vx, vz, *t234, pl, clamped);
}

/* the wrist-singular case of kinematics._branch_general: the two θ3 branches of the family member nearest
 * θ6 = ref6 (0 without a reference): ST_VALID with qa, qb; ST_NONE when the arm cannot reach; ST_HANDOFF
 * when it reaches only by the domain tolerance (numpy verifies such a seed by its FK) */
static int singular_pair(const double *P, double t1, double vx, double vz, double Pw, double Mm, double sB,
                         double cB, int i5, double ref6, double qa[6], double qb[6])
{
    int near_zero = sB < cB, clamped;
    double B = atan2(sB, cB), t5 = i5 ? -2.0 * B : 2.0 * B, Mi = i5 ? Mm + PI_ : Mm;
    double fixed = near_zero ? 2.0 * Pw : 2.0 * Mi, t234, t6, pl[4];
    if (!family(P, vx, vz, fixed, isnan(ref6) ? 0.0 : ref6, near_zero, &t234, &t6, pl, &clamped)) return ST_NONE;
    if (clamped) return ST_HANDOFF;
    arm(P, t1, t234, t5, isnan(ref6) ? wrapa(t6) : t6, pl, qa, qb);
    return ST_VALID;
}

/* the nominal FK error (max of m and rad) of joints q against the pose (r, t): kinematics._fk_error */
static double nominal_error(const double *P, const double q[6], const double r[4], const double t[3])
{
    double hc[6], hs[6], rr[4], tt[3], e[6];
    halves(q, hc, hs);
    poe_cs(P + P_NOM, hc, hs, rr, tt, NULL);
    return pose_err(r, t, rr, tt, e);
}

/* the near-singular (not singular) case of kinematics._branch_general: the half-angle regular solution,
 * or, where the numpy solver tries it (a reference θ6, or the regular one out of reach), the member of
 * the almost singular family, kept only if it reproduces the pose (r, t) to FALLBACK_TOLERANCE */
static int near_pair(const double *P, const double r[4], const double t[3], double t1, double vx, double vz,
                     double Pw, double Mm, double sB, double cB, double un, int i5, double ref6, double qa[6],
                     double qb[6])
{
    int near_zero = sB < cB, nearsing = fmin(sB, cB) < P[P_NSING] * un, clamped = 0, found = 0;
    double B = atan2(sB, cB), t5 = i5 ? -2.0 * B : 2.0 * B, Mi = i5 ? Mm + PI_ : Mm;
    double fixed = near_zero ? 2.0 * Pw : 2.0 * Mi, pl[4];
    double t234 = Pw + Mi, t6 = wrapa(Pw - Mi);
    int ok = planar(P, vx, vz, t234, pl, &clamped);
    if (ok && clamped) return ST_HANDOFF;      /* numpy verifies a seed inside only by the tolerance */
    if (ok) { arm(P, t1, t234, t5, t6, pl, qa, qb); found = 1; }
    if (nearsing && (!isnan(ref6) || !ok)) {
        double t6w = !isnan(ref6) ? ref6 : (near_zero ? fixed - t234 : t234 - fixed), ft234, ft6, fpl[4];
        int fclamped;      /* (not needed: the member is verified by its FK) */
        if (family(P, vx, vz, fixed, t6w, near_zero, &ft234, &ft6, fpl, &fclamped)) {
            double ca[6], cb[6];
            arm(P, t1, ft234, t5, isnan(ref6) ? wrapa(ft6) : ft6, fpl, ca, cb);
            if (nominal_error(P, ca, r, t) <= P[P_FALLBACK_TOL] && nominal_error(P, cb, r, t) <= P[P_FALLBACK_TOL]) {
                memcpy(qa, ca, sizeof ca);
                memcpy(qb, cb, sizeof cb);
                found = 1;
            }
        }
    }
    return found ? ST_VALID : ST_NONE;
}

/* the nominal closed form of one pose, every branch; ref6: the reference θ6 of the singular wrist (NAN: none) */
static void nominal_ik(const double *P, const double r[4], const double t[3], double ref6, nominal_t *out)
{
    const double d1 = P[P_D1], a3 = P[P_A3], d4 = P[P_D4], d5 = P[P_D5], d6x2 = 2.0 * P[P_D6];
    const double S2 = P[P_S2], D2 = P[P_D2], e0 = P[P_E0], sk = P[P_SK], A2 = P[P_A2K], a3s = P[P_A3S];
    const double S = P[P_S], D = P[P_D], m = P[P_MARGIN];
    const double rw = r[0], rx = r[1], ry = r[2], rz = r[3];
    double xx = rx * rx, yy = ry * ry, zz = rz * rz, xy = rx * ry, xz = rx * rz, yz = ry * rz;
    double wx = rw * rx, wy = rw * ry, wz = rw * rz;
    double h02 = xz + wy, h12 = yz - wx, h22 = 0.5 - xx - yy;
    double p5x = t[0] - d6x2 * h02, p5y = t[1] - d6x2 * h12, p5z = t[2] - d6x2 * h22;
    double rho2 = p5x * p5x + p5y * p5y, rho = sqrt(rho2);
    out->sin5[0] = out->sin5[1] = 0.0;
    out->sw[0] = out->sw[1] = 0.0;
    out->cylinder = 0;
    out->regular[0] = out->regular[1] = 0;
    if (!(rho - d4 > m)) {
        int st = rho < d4 - m ? ST_NONE : ST_HANDOFF;
        out->cylinder = st == ST_NONE;
        for (int b = 0; b < 8; b++) { out->status[b] = st; out->viol[b] = d4 - rho; }
        return;
    }
    double w = sqrt((rho - d4) * (rho + d4));
    double vz = p5z - d1, ir = 1.0 / rho2, px = p5x * ir, py = p5y * ir, pxd = px * d4, pyd = py * d4;
    double h00 = 0.5 - yy - zz, h01 = xy - wz, h10 = xy + wz, h11 = 0.5 - xx - zz, h20 = xz - wy, h21 = yz + wx;
    for (int i1 = 0; i1 < 2; i1++) {
        double sw = i1 ? -w : w;
        double c1 = px * sw - pyd, s1 = py * sw + pxd;
        double t1 = atan2(s1, c1);
        double ax = c1 * h02 + s1 * h12;
        double hyp2 = ax * ax + h22 * h22;
        out->sw[i1] = w;
        if (!(hyp2 >= P[P_NEAR2])) {
            /* at or near the singular wrist: the numpy solver's special cases (kinematics._branch_general) */
            double Pw, Mm, sB2, cB2;
            wrist_halves(r, c1, s1, &Pw, &Mm, &sB2, &cB2);
            double sB = sqrt(sB2), cB = sqrt(cB2), un = sqrt(sB2 + cB2);
            for (int i5 = 0; i5 < 2; i5++) {
                int base = 4 * i1 + 2 * i5, st;
                if (fmin(sB, cB) <= P[P_WSING] * un)
                    st = singular_pair(P, t1, sw, vz, Pw, Mm, sB, cB, i5, ref6, out->q[base], out->q[base + 1]);
                else
                    st = near_pair(P, r, t, t1, sw, vz, Pw, Mm, sB, cB, un, i5, ref6, out->q[base], out->q[base + 1]);
                out->status[base] = out->status[base + 1] = st;
                out->viol[base] = out->viol[base + 1] = 0.0;
            }
            continue;
        }
        double hyp = sqrt(hyp2);
        out->sin5[i1] = 2.0 * hyp;
        double t234 = atan2(-h22, -ax);
        double c5 = s1 * h02 - c1 * h12;
        double t5 = atan2(hyp, c5);
        double e1 = c1 * h01 + s1 * h11, e2 = c1 * h00 + s1 * h10, t6;
        if (c5 >= 0.0) t6 = atan2(h20 - e1, h21 + e2) - t234;
        else t6 = t234 - atan2(-h20 - e1, h21 - e2);
        if (t6 >= PI_) t6 -= TWO_PI_;
        else if (t6 < -PI_) t6 += TWO_PI_;
        out->regular[i1] = 1;
        out->t1[i1] = t1;
        out->t6[i1] = t6;
        double k = d5 / hyp, ds = k * h22, dc = k * ax;
        for (int i5 = 0; i5 < 2; i5++) {
            int base = 4 * i1 + 2 * i5;
            if (i5) {
                ds = -ds; dc = -dc;
                t234 = t234 >= 0.0 ? t234 - PI_ : t234 + PI_;
                t6 = t6 >= 0.0 ? t6 - PI_ : t6 + PI_;
                t5 = -t5;
            }
            double x4 = sw + ds, z4 = vz - dc, L2 = x4 * x4 + z4 * z4;
            double lo = D + m, hi = S - m;
            if (!(L2 > lo * lo && L2 < hi * hi)) {
                double L = sqrt(L2);
                int st = ST_HANDOFF;
                double v = 0.0;
                if (L > S + m) { st = ST_NONE; v = L - S; }
                else if (L < D - m) { st = ST_NONE; v = D - L; }
                out->status[base] = out->status[base + 1] = st;
                out->viol[base] = out->viol[base + 1] = v;
                continue;
            }
            double X = L2 - e0, Y = sqrt((S2 - L2) * (L2 - D2));
            double t3 = atan2(Y, sk * X);
            double xb = A2 + a3s * X, yb = a3 * Y;
            double zx = z4 * xb, xy4 = x4 * yb, xx4 = x4 * xb, zy = z4 * yb;
            double t2a = atan2(zx - xy4, xx4 + zy), t2b = atan2(zx + xy4, xx4 - zy);
            double *qa = out->q[base], *qb = out->q[base + 1];
            qa[0] = t1; qa[1] = t2a; qa[2] = t3; qa[3] = wrapa(t234 - t2a - t3); qa[4] = t5; qa[5] = t6;
            qb[0] = t1; qb[1] = t2b; qb[2] = -t3; qb[3] = wrapa(t234 - t2b + t3); qb[4] = t5; qb[5] = t6;
            out->status[base] = out->status[base + 1] = ST_VALID;
        }
    }
}

/* ---- configuration labels (calibrated._labels, _branch_kept, _layout_ok) ---- */

/* the labels from the half-angle cosines and sines of q (no trigonometry: double-angle and sum formulas) */
static void labels(const double *P, const double q[6], const double hc[6], const double hs[6], double l[3])
{
    l[0] = wrapa(q[2]);
    l[1] = wrapa(q[4]);
    double c2 = hc[1] * hc[1] - hs[1] * hs[1], s2 = 2.0 * hc[1] * hs[1];
    double c3 = hc[2] * hc[2] - hs[2] * hs[2], s3 = 2.0 * hc[2] * hs[2];
    double c4 = hc[3] * hc[3] - hs[3] * hs[3], s4 = 2.0 * hc[3] * hs[3];
    double c23 = c2 * c3 - s2 * s3, s23 = s2 * c3 + c2 * s3;
    double s234 = s23 * c4 + c23 * s4;
    l[2] = P[P_A2] * c2 + P[P_A3] * c23 + P[P_D5] * s234;
}

/* calibrated._branch_kept from label `first` on (1: the elbow left out) */
static int labels_kept(const double *P, const double ls[3], const double lr[3], int first)
{
    double band = P[P_BAND];
    double bands[3] = {band, band, band * P[P_REACH]};
    for (int k = first; k < 3; k++) {
        int same = (ls[k] >= 0.0) == (lr[k] >= 0.0);
        int near = fabs(ls[k]) <= bands[k] || fabs(lr[k]) <= bands[k];
        if (k == 1) near = near || (PI_ - fabs(ls[1]) <= band) || (PI_ - fabs(lr[1]) <= band);
        if (!(same || near)) return 0;
    }
    return 1;
}

static int branch_kept(const double *P, const double ls[3], const double lr[3])
{
    return labels_kept(P, ls, lr, 0);
}

static int layout_ok(const double *P, const double q[6], int b)
{
    double band = P[P_BAND], t3 = q[2], t5 = q[4];
    int i5 = (b >> 1) & 1, i3 = b & 1;
    int ok5 = ((t5 < 0.0) == (i5 == 1)) || fabs(t5) <= band || PI_ - fabs(t5) <= band;
    int ok3 = ((t3 < 0.0) == (i3 == 1)) || fabs(t3) <= band;
    return ok5 && ok3;
}

/* ---- the refinement of one branch ---- */

/* Newton from seed q0 towards (rt, tt).  Returns 1 and the wrapped joints in q with their final error
 * in *res when accepted (the acceptance of calibrated.py), else 0. */
static int refine(const double *P, const double rt[4], const double tt[3], const double q0[6], int b,
                  double q[6], double *res)
{
    double r[4], t[3], e[6], J[36];  /* J is factored in place: it holds the LU of the latest Jacobian */
    int piv[6], have_lu = 0;
    int max_steps = (int)P[P_MAX_STEPS], every = (int)P[P_JAC_EVERY];
    double stop = P[P_STOP];
    if (every < 1) every = 1;
    double hc[6], hs[6], ls[3], lr[3];
    memcpy(q, q0, 6 * sizeof(double));
    halves(q, hc, hs);
    labels(P, q0, hc, hs, ls);
    poe_cs(P, hc, hs, r, t, J);
    double size = pose_err(rt, tt, r, t, e);
    int it;
    for (it = 0; it < max_steps && size > stop; it++) {
        if (every == 1) {
            if (!solve6(J, e)) return 0;
        } else {
            if (it % every == 0) have_lu = lu6(J, piv);
            if (!have_lu) return 0;
            lu6_solve(J, piv, e);
        }
        for (int k = 0; k < 6; k++) q[k] += e[k];
        halves_step(e, hc, hs);
        frames_t f;
        poe_fr(P, hc, hs, r, t, &f);
        double sn = pose_err(rt, tt, r, t, e);
        if (!(sn < INFINITY) || (it >= 2 && sn > size)) return 0;  /* diverging: the robust path decides */
        size = sn;
        /* the Jacobian only where another step follows (most branches stop after their third) */
        if ((it + 1) % every == 0 && size > stop && it + 1 < max_steps) jacobian(P, &f, t, J);
    }
    if (!(size <= stop)) return 0;
    for (int k = 0; k < 6; k++) q[k] = wrapa(q[k]);
    /* No second FK of the returned (wrapped) joints: wrapping by 2π only flips the sign of a joint's half
     * angles (the same rotation), and the half angles carried by halves_step differ from fresh ones of q by
     * a few ulp a step (at most 8 steps), which moves the FK by below 1e-13 m on any model: the error of
     * the returned joints is at most STOP + 1e-13, within ACCURACY.  The labels use only products of two
     * half angles (sign-free). */
    double fin = size;
    labels(P, q, hc, hs, lr);
    if (!branch_kept(P, ls, lr) || !layout_ok(P, q, b)) return 0;
    *res = fin;
    return 1;
}

/* ---- refine on four branches at once ----
 *
 * The same operations as refine, lane by lane and in the same order (so the same bits: no contraction
 * into fused multiply-adds under -std=c99), on GCC vector types of four doubles: the product of
 * exponentials, the Jacobian, the pose error, the half angles (sincos_poly) and their steps of four seeds
 * advance together; the 6×6 solves too (pivoted lane by lane by selects), while a pose error of 0.04 rad
 * or more (pose_err itself, by atan2) and the checks stay per lane.  A lane that has stopped is
 * given a zero step, which leaves its half angles, and so its FK, bit for bit as they were.  Compiled for
 * AVX2 on x86-64 and used where the CPU has it (on two-double SSE2 vectors the selects make it slower
 * than one seed at a time, which is what runs elsewhere). */

#if (defined(__GNUC__) || defined(__clang__)) && defined(__x86_64__) && !defined(UR3DQ_NO_LANES)
#define HAVE_LANES 1
#else
#define HAVE_LANES 0
#endif
static int lanes_ok = 0;    /* set at import: HAVE_LANES and the CPU has AVX2 */

#if HAVE_LANES
#if defined(__GNUC__) && !defined(__clang__)
/* (GCC 12 takes a write to one lane of a vector for a use of the others: its warnings here are false) */
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
typedef double v4 __attribute__((vector_size(32)));
typedef long long v4i __attribute__((vector_size(32)));
#define NL 4
#define ALWAYS static inline __attribute__((always_inline))

/* lane by lane: mask ? a : b (mask lanes all ones or all zeros), and |x| (the sign bit cleared, as fabs) */
#define SELECT4(mask, a, b) ((v4)(((v4i)(a) & (mask)) | ((v4i)(b) & ~(mask))))
#define NOSIGN 0x7fffffffffffffffLL
#define FABS4(x) ((v4)((v4i)(x) & (v4i){NOSIGN, NOSIGN, NOSIGN, NOSIGN}))

/* rotv on four lanes of r, of one vector (vx, vy, vz) */
ALWAYS void rotv4(const v4 r[4], double vx, double vy, double vz, v4 out[3])
{
    v4 cx = r[2] * vz - r[3] * vy, cy = r[3] * vx - r[1] * vz, cz = r[1] * vy - r[2] * vx;
    v4 cx2 = r[2] * cz - r[3] * cy, cy2 = r[3] * cx - r[1] * cz, cz2 = r[1] * cy - r[2] * cx;
    out[0] = vx + 2.0 * (r[0] * cx + cx2);
    out[1] = vy + 2.0 * (r[0] * cy + cy2);
    out[2] = vz + 2.0 * (r[0] * cz + cz2);
}

ALWAYS void qmul4(const v4 a[4], const v4 b[4], v4 o[4])
{
    v4 w = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
    v4 x = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
    v4 y = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
    v4 z = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
    o[0] = w; o[1] = x; o[2] = y; o[3] = z;
}

static const v4 ONES = {1.0, 1.0, 1.0, 1.0};
#define SPLAT(x) (ONES * (x))      /* x in every lane (× 1: exact) */

/* a four-lane quaternion by a constant one */
ALWAYS void qmul4c(const v4 a[4], const double *b, v4 o[4])
{
    v4 bb[4] = {SPLAT(b[0]), SPLAT(b[1]), SPLAT(b[2]), SPLAT(b[3])};
    qmul4(a, bb, o);
}

/* poe_fr on four lanes, with the frames (rr: the rotation before each joint, pt: the point on its axis) */
ALWAYS void poe4(const double *P, const v4 hc[6], const v4 hs[6], v4 r[4], v4 t[3], v4 rr[6][4], v4 pt[6][3])
{
    POE_BODY(v4, qmul4, qmul4c, rotv4, P, hc, hs, r, t, rr, pt, 1);
}

#define AXIS1_LANES(k) (axis1[k])

ALWAYS void jacobian4(const double *P, const v4 rr[6][4], const v4 pt[6][3], const v4 t[3], v4 *J)
{
    v4 axis1[3];     /* ω1 in every lane */
    for (int k = 0; k < 3; k++)
        for (int l = 0; l < NL; l++) axis1[k][l] = P[P_OMEGA + k];
    JACOBIAN_BODY(v4, rotv4, AXIS1_LANES, P, rr, pt, t, J);
}

/* pose_err on four lanes: the series branch as a vector, a lane outside it by pose_err itself */
ALWAYS void pose_err4(const double rt[4], const double tt[3], const v4 r[4], const v4 t[3], v4 e[6], double size[NL])
{
    ERROR_ROTATION(v4, rt, r);
    v4 vn2 = ex * ex + ey * ey + ez * ez, aw_, vn;
    for (int l = 0; l < NL; l++) { aw_[l] = fabs(ew[l]); vn[l] = sqrt(vn2[l]); }
    v4 ia = 1.0 / aw_, x2 = vn2 * ia * ia;
    v4 pz = ATAN_SERIES(x2);
    v4 scale = 2.0 * pz * ia;
    v4 ang = scale * vn;
    for (int l = 0; l < NL; l++) if (ew[l] < 0.0) scale[l] = -scale[l];   /* (× sgn: exact) */
    ERROR_VECTOR(e, tt, t, scale);
    v4 dp2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
    for (int l = 0; l < NL; l++) {
        if (vn2[l] < 4e-4 * (aw_[l] * aw_[l])) {
            double dp = sqrt(dp2[l]), sz = dp > ang[l] ? dp : ang[l];
            size[l] = sz == sz ? sz : INFINITY;
        } else {
            double rl[4] = {r[0][l], r[1][l], r[2][l], r[3][l]}, tl[3] = {t[0][l], t[1][l], t[2][l]}, el[6];
            size[l] = pose_err(rt, tt, rl, tl, el);
            for (int k = 0; k < 6; k++) e[k][l] = el[k];
        }
    }
}

/* sincos_poly on four lanes (a lane at 1e6 or more, or not finite, by libm, as there) */
ALWAYS void sincos4(const v4 *xp, v4 *s, v4 *c)
{
    v4 x = *xp, kd = (x * (2.0 / PI_) + ROUND_MAGIC) - ROUND_MAGIC;
    v4 r = (x - kd * PIO2_1) - kd * PIO2_1T, r2 = r * r;
    v4 sr = SIN_POLY(r, r2), cr = COS_POLY(r2);
    v4i n = __builtin_convertvector(kd, v4i), one = {1, 1, 1, 1}, two = {2, 2, 2, 2};
    v4i odd = (n & one) == one, neg_s = (n & two) == two, neg_c = ((n + one) & two) == two;
    v4 so = SELECT4(odd, cr, sr), co = SELECT4(odd, sr, cr);
    *s = SELECT4(neg_s, -so, so);
    *c = SELECT4(neg_c, -co, co);
    for (int l = 0; l < NL; l++)
        if (!(fabs(x[l]) < 1e6)) { double s_, c_; sincos(x[l], &s_, &c_); (*s)[l] = s_; (*c)[l] = c_; }
}

/* halves_step on four lanes (a lane with a step of 0.06 rad or more, or not finite, by sincos4) */
ALWAYS void halves_step4(const v4 dq[6], v4 hc[6], v4 hs[6])
{
    for (int i = 0; i < 6; i++) {
        v4 x = 0.5 * dq[i], x2 = x * x;
        v4 sx = STEP_SIN(x, x2), cx = STEP_COS(x2);
        v4i big = FABS4(x) < SPLAT(0.03);
        big = ~big;     /* (NaN too) */
        if (big[0] | big[1] | big[2] | big[3]) {
            v4 s2, c2;
            sincos4(&x, &s2, &c2);
            sx = SELECT4(big, s2, sx);
            cx = SELECT4(big, c2, cx);
        }
        v4 c = hc[i], s = hs[i];
        hc[i] = c * cx - s * sx;
        hs[i] = s * cx + c * sx;
    }
}

/* solve6 on four lanes (A, b: J and e of each lane; x overwrites b): the same pivots (the first largest),
 * the rows swapped lane by lane by selects, the same operations in the same order; ok[l] = 0 where a
 * lane's pivot is not above 1e-300 (its x is then not used) */
ALWAYS void solve6_4(const v4 *A, v4 b[6], int ok[NL])
{
    v4 M[6][7], inv[6];
    UNROLL for (int i = 0; i < 6; i++) {
        UNROLL for (int j = 0; j < 6; j++) M[i][j] = A[i * 6 + j];
        M[i][6] = b[i];
    }
    for (int l = 0; l < NL; l++) ok[l] = 1;
    UNROLL for (int k = 0; k < 6; k++) {
        v4 m = FABS4(M[k][k]);
        v4i p = {k, k, k, k};
        UNROLL for (int i = k + 1; i < 6; i++) {
            v4 v = FABS4(M[i][k]);
            v4i gt = v > m;
            m = SELECT4(gt, v, m);
            p = (gt & (v4i){i, i, i, i}) | (~gt & p);
        }
        for (int l = 0; l < NL; l++) ok[l] &= m[l] > 1e-300;
        UNROLL for (int j = k; j < 7; j++) {
            v4 orig = M[k][j];
            UNROLL for (int i = k + 1; i < 6; i++) {
                v4i sel = p == (v4i){i, i, i, i};
                M[k][j] = SELECT4(sel, M[i][j], M[k][j]);
                M[i][j] = SELECT4(sel, orig, M[i][j]);
            }
        }
        ELIMINATE_BELOW(v4, M, inv, k);
    }
    BACK_SUBSTITUTE(v4, M, inv, b);
}

/* refine of up to four seeds q0[0..m-1] (branches b[]): ok[l], q[l], res[l] as refine's return value,
 * joints and error.  Only for P_JAC_EVERY = 1 (Newton; the caller uses refine otherwise). */
__attribute__((target("avx2")))
static void refine_lanes(const double *P, const double rt[4], const double tt[3], int m, const double *const *q0,
                         const int *b, double (*q)[6], double *res, int *ok)
{
    v4 hc[6], hs[6], r[4], t[3], e[6], J[36], rr[6][4], pt[6][3];
    double ls[NL][3], size[NL], sn[NL];
    int state[NL];    /* 0 running, 1 stopped, -1 failed */
    int max_steps = (int)P[P_MAX_STEPS];
    double stop = P[P_STOP];
    for (int l = 0; l < NL; l++) memcpy(q[l], q0[l < m ? l : 0], 6 * sizeof(double));
    for (int k = 0; k < 6; k++) {          /* halves, four lanes at once */
        v4 x;
        for (int l = 0; l < NL; l++) x[l] = 0.5 * q[l][k];
        sincos4(&x, &hs[k], &hc[k]);
    }
    for (int l = 0; l < NL; l++) {
        double hcl[6], hsl[6];
        for (int k = 0; k < 6; k++) { hcl[k] = hc[k][l]; hsl[k] = hs[k][l]; }
        labels(P, q[l], hcl, hsl, ls[l]);
    }
    poe4(P, hc, hs, r, t, rr, pt);
    jacobian4(P, rr, pt, t, J);
    pose_err4(rt, tt, r, t, e, size);
    for (int l = 0; l < NL; l++) state[l] = l < m && size[l] > stop ? 0 : 1;
    for (int it = 0; it < max_steps; it++) {
        int any = 0, solved[NL];
        v4 dq[6];
        for (int k = 0; k < 6; k++) dq[k] = e[k];
        solve6_4(J, dq, solved);
        for (int l = 0; l < NL; l++) {
            if (state[l] == 0 && !solved[l]) state[l] = -1;
            if (state[l] != 0) {
                for (int k = 0; k < 6; k++) dq[k][l] = 0.0;    /* a stopped lane: a zero step */
                continue;
            }
            for (int k = 0; k < 6; k++) q[l][k] += dq[k][l];
            any = 1;
        }
        if (!any) break;
        halves_step4(dq, hc, hs);
        poe4(P, hc, hs, r, t, rr, pt);
        pose_err4(rt, tt, r, t, e, sn);
        int more = 0;
        for (int l = 0; l < NL; l++) {
            if (state[l] != 0) continue;
            if (!(sn[l] < INFINITY) || (it >= 2 && sn[l] > size[l])) { state[l] = -1; continue; }
            size[l] = sn[l];
            if (!(size[l] > stop)) state[l] = 1;
            else more = 1;
        }
        if (!more) break;
        if (it + 1 < max_steps) jacobian4(P, rr, pt, t, J);
    }
    for (int l = 0; l < m; l++) {
        ok[l] = 0;
        if (state[l] < 0 || !(size[l] <= stop)) continue;
        double hcl[6], hsl[6], lr[3];
        for (int k = 0; k < 6; k++) { q[l][k] = wrapa(q[l][k]); hcl[k] = hc[k][l]; hsl[k] = hs[k][l]; }
        labels(P, q[l], hcl, hsl, lr);
        if (!branch_kept(P, ls[l], lr) || !layout_ok(P, q[l], b[l])) continue;
        res[l] = size[l];
        ok[l] = 1;
    }
}

#endif /* HAVE_LANES */

/* the margin (m) by which a nominally unreachable branch of θ1 root i1 must miss the nominal domain
 * to be unreachable on the calibrated model (see calibrated_kernel.py); INFINITY: no verdict */
/* the first-order bounds of the early verdict (see calibrated_kernel.py) at the wrist point's in-plane
 * distance sw: how far the wrist point (d5v), sw (dsw), θ1 (dth1) and a × z6 (eps) can move between a
 * calibrated solution's pose and the nominal pose of its joints; 0 where sw ≤ 4 d5v (no bound used) */
typedef struct { double d5v, dsw, dth1, eps; } moves_t;

static int first_order_moves(const double *P, double sw, moves_t *m)
{
    double dq = P[P_DELTA_Q], d4 = P[P_D4];
    m->d5v = P[P_DELTA_P] + 2.0 * dq * P[P_D6];                 /* the wrist point moves by at most this */
    if (!(sw > 4.0 * m->d5v)) return 0;
    double rho = sqrt(sw * sw + d4 * d4);
    m->dsw = m->d5v * rho / sw;                                 /* sw = sqrt(rho^2 - d4^2) */
    m->dth1 = m->d5v * (sw + d4) / (rho * sw);                  /* θ1 = atan2(p5y, p5x) + asin(d4 / rho) */
    m->eps = m->dth1 + 2.0 * dq;                                /* a × z6, |a × z6| = |sin θ5| */
    return 1;
}

static double verdict_margin(const double *P, const nominal_t *nom, int i1)
{
    moves_t m;
    if (!first_order_moves(P, nom->sw[i1], &m)) return INFINITY;
    double s5 = nom->sin5[i1];
    if (!(s5 > 4.0 * m.eps)) return INFINITY;
    double du5 = asin(m.eps / s5) + m.dth1;                   /* the wrist-2 axis, in the turning arm plane */
    double dl = m.dsw + m.d5v + P[P_D5] * du5;                /* L = |(sw, vz) + d5 (in-plane axis 5)| */
    return P[P_VERDICT] * dl;
}

/* ---- the exact elbow verdict (calibrated_kernel.elbow_geometry; see its module docstring) ---- */

static inline double dot3(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* The hull, relative to c, of {x in [c - W, c + W] : A cos x + B sin x + C in [lo, hi]} (W < π/2): 1 with
 * [*rlo, *rhi], 0 when empty.  The set is x - phi in ±[alo, ahi]; each of its two arcs is cut by the window
 * (in all three 2π shifts) and the pieces are joined, a superset of the true set. */
static int window_set(double A, double B, double C, double lo, double hi, double c, double W,
                      double *rlo, double *rhi)
{
    double R = hypot(A, B);
    if (!(R > 1e-300)) {
        if (!(C >= lo && C <= hi)) return 0;
        *rlo = -W; *rhi = W;
        return 1;
    }
    double ulo = (lo - C) / R, uhi = (hi - C) / R;
    if (ulo > 1.0 || uhi < -1.0) return 0;
    if (!(ulo == ulo && uhi == uhi)) { *rlo = -W; *rhi = W; return 1; }
    double phi = atan2(B, A), alo = acos(fmin(1.0, fmax(-1.0, uhi))), ahi = acos(fmin(1.0, fmax(-1.0, ulo)));
    double best_lo = INFINITY, best_hi = -INFINITY;
    for (int sgn = -1; sgn <= 1; sgn += 2) {
        double a = sgn > 0 ? phi + alo : phi - ahi, b = sgn > 0 ? phi + ahi : phi - alo;
        double mid = wrapa(0.5 * (a + b) - c), half = 0.5 * (b - a);
        for (int k = -1; k <= 1; k++) {
            double l = fmax(mid - half + k * TWO_PI_, -W), h = fmin(mid + half + k * TWO_PI_, W);
            if (l <= h) { best_lo = fmin(best_lo, l); best_hi = fmax(best_hi, h); }
        }
    }
    if (!(best_lo <= best_hi)) return 0;
    *rlo = best_lo; *rhi = best_hi;
    return 1;
}

/* the largest and smallest of cos(x - phi) over x in [a, b] (b - a < 2π) */
static void cos_range(double phi, double a, double b, double *cmin, double *cmax)
{
    double half = 0.5 * (b - a), ca = cos(a - phi), cb = cos(b - phi);
    *cmax = fabs(wrapa(phi - 0.5 * (a + b))) <= half ? 1.0 : fmax(ca, cb);
    *cmin = fabs(wrapa(phi + PI_ - 0.5 * (a + b))) <= half ? -1.0 : fmin(ca, cb);
}

/* Which branches of the flange pose (rt, tt) have no calibrated solution by the exact elbow geometry:
 * out[b] = 1 (else 0).  Every solution has θ1 with (G(Z) - c1)·n1(θ1) in [g5lo, g5hi]: none, and the pose
 * has no solution.  For a θ1 root away from the shoulder and wrist singularities (where the first-order
 * bounds of the early verdict give the root's θ1 and each wrist's θ6 to within the windows W1, W6, with
 * the factor VERDICT: a solution on a branch of the root has its θ1 and θ6 there, and its configuration
 * labels cannot be the other root's or wrist's), θ1 is in the window's part of that set, θ6 where the
 * plane condition (X(θ6) - c1)·n1 in [glo, ghi] holds for some such θ1 (n1 turns by at most the θ1
 * interval's half-width), and the elbow |X(θ6) - c1| must be in [hlo, hhi] there: when it is not, the
 * root's branches of that wrist are unreachable (both elbows).  Where the shoulder label may be near 0, a
 * solution of one root may be accepted on the other's branches: a wrist's branches are then marked only
 * when neither root has a solution of it.  Returns 1 when some branch is marked. */
static int elbow_verdict(const double *P, const double rt[4], const double tt[3], const nominal_t *nom, int out[8])
{
    const double *c1 = P + P_GEO_C1, *w1 = P + P_GEO_W1, *w2 = P + P_GEO_W2, *w1x2 = P + P_GEO_W1X2;
    double w12 = P[P_GEO_W12], rho6 = P[P_GEO_RHO6], band = P[P_BAND];
    double p5[3], xc[3], aw[3], bw[3], d[3], dx[3];
    int any = 0;
    for (int b = 0; b < 8; b++) out[b] = 0;
    for (int k = P_GEO_C1; k <= P_GEO_RHO6; k++)
        if (!isfinite(P[k])) return 0;      /* a degenerate table (parallel axes): no exact verdict */
    rotv(rt, P[P_GEO_Z], P[P_GEO_Z + 1], P[P_GEO_Z + 2], p5);
    rotv(rt, P[P_GEO_XC], P[P_GEO_XC + 1], P[P_GEO_XC + 2], xc);
    rotv(rt, P[P_GEO_A], P[P_GEO_A + 1], P[P_GEO_A + 2], aw);
    rotv(rt, P[P_GEO_B], P[P_GEO_B + 1], P[P_GEO_B + 2], bw);
    for (int k = 0; k < 3; k++) {
        d[k] = p5[k] + tt[k] - c1[k];
        dx[k] = xc[k] + tt[k] - c1[k];
    }
    /* f(θ1) = (G(Z) - c1)·R(ω1, θ1) ω2 = C1 + A1 cos θ1 + B1 sin θ1 */
    double dw1 = dot3(d, w1), A1 = dot3(d, w2) - dw1 * w12, B1 = dot3(d, w1x2), C1 = dw1 * w12;
    double g5lo = P[P_GEO_G5LO], g5hi = P[P_GEO_G5HI], R1 = hypot(A1, B1);
    if (R1 + C1 < g5lo || C1 - R1 > g5hi) {
        for (int b = 0; b < 8; b++) out[b] = 1;
        return 1;
    }
    if (nom->cylinder) return 0;
    double dq = P[P_DELTA_Q], f = P[P_VERDICT], sw = nom->sw[0];
    moves_t mv;
    if (!first_order_moves(P, sw, &mv)) return 0;
    double eps = mv.eps;
    /* the shoulder label |v_x| near 0: a solution of one root may be accepted on the other's branches, so a
     * wrist's branches are unreachable only when neither root has a solution of that wrist */
    int ambiguous = !(sw - f * mv.dsw > band * P[P_REACH]);
    int none[2][2] = {{0, 0}, {0, 0}};   /* no solution near root i1's wrist i5 */
    double W1 = f * mv.dth1;
    if (!(W1 < 1.5)) return 0;
    double ndx = sqrt(dot3(dx, dx));
    double E0 = dot3(dx, dx) + rho6 * rho6, EA = 2.0 * rho6 * dot3(dx, aw), EB = -2.0 * rho6 * dot3(dx, bw);
    double ER = hypot(EA, EB), ephi = atan2(EB, EA);
    double hlo2 = P[P_GEO_HLO] * P[P_GEO_HLO], hhi2 = P[P_GEO_HHI] * P[P_GEO_HHI];
    for (int i1 = 0; i1 < 2; i1++) {
        if (!nom->regular[i1]) continue;
        double s5 = nom->sin5[i1];
        double lo1, hi1;
        if (!window_set(A1, B1, C1, g5lo, g5hi, nom->t1[i1], W1, &lo1, &hi1)) {
            none[i1][0] = none[i1][1] = 1;   /* no θ1 of this root */
            continue;
        }
        if (!(s5 > 4.0 * eps && s5 > band + f * eps)) continue;  /* the wrist label θ5 is not near 0 or π */
        double W6 = f * (2.0 * dq + asin(fmin(1.0, eps / s5)));
        if (!(W6 < 1.5)) continue;
        double tc = nom->t1[i1] + 0.5 * (lo1 + hi1), hw = 0.5 * (hi1 - lo1);
        double ct = cos(tc), st = sin(tc), n[3];
        for (int k = 0; k < 3; k++) n[k] = w2[k] * ct + w1x2[k] * st + w1[k] * w12 * (1.0 - ct);
        /* over the θ1 interval n1 = R(ω1, δ) nc, |δ| ≤ hw: y·n1 moves by at most (1 − cos hw)|y| + sin hw |y·m|,
         * m = ω1 × nc, for y = X(θ6) − c1 = dx + rho6 (aw cos θ6 − bw sin θ6) */
        double m[3] = {w1[1] * n[2] - w1[2] * n[1], w1[2] * n[0] - w1[0] * n[2], w1[0] * n[1] - w1[1] * n[0]};
        double kap = (1.0 - cos(hw)) * (ndx + rho6) + sin(hw) * (fabs(dot3(dx, m)) + rho6 * hypot(dot3(aw, m), dot3(bw, m)));
        double A6 = rho6 * dot3(aw, n), B6 = -rho6 * dot3(bw, n), C6 = dot3(dx, n);
        for (int i5 = 0; i5 < 2; i5++) {
            double t6 = nom->t6[i1];
            if (i5) t6 = t6 >= 0.0 ? t6 - PI_ : t6 + PI_;
            double lo6, hi6, cmin, cmax;
            int reach = window_set(A6, B6, C6, P[P_GEO_GLO] - kap, P[P_GEO_GHI] + kap, t6, W6, &lo6, &hi6);
            if (reach) {
                cos_range(ephi, t6 + lo6, t6 + hi6, &cmin, &cmax);
                reach = !(E0 + ER * cmax < hlo2 || E0 + ER * cmin > hhi2);   /* (NaN: reachable) */
            }
            if (!reach) none[i1][i5] = 1;
        }
    }
    for (int i1 = 0; i1 < 2; i1++)
        for (int i5 = 0; i5 < 2; i5++)
            if (none[i1][i5] && (!ambiguous || none[1 - i1][i5])) {
                out[4 * i1 + 2 * i5] = out[4 * i1 + 2 * i5 + 1] = 1;
                any = 1;
            }
    return any;
}

/* ---- the robust damped path (calibrated._refine), for one branch ---- */

/* the normal equations of a Jacobian: A = JᵀJ (symmetric: the same sums, in the same order, both ways), g = Jᵀe */
static void normal_equations(const double *J, const double e[6], double A[36], double g[6])
{
    for (int i = 0; i < 6; i++) {
        double bi = 0.0;
        for (int k = 0; k < 6; k++) bi += J[k * 6 + i] * e[k];
        g[i] = bi;
        for (int j = 0; j <= i; j++) {
            double a = 0.0;
            for (int k = 0; k < 6; k++) a += J[k * 6 + i] * J[k * 6 + j];
            A[i * 6 + j] = A[j * 6 + i] = a;
        }
    }
}

/* (A0 + lam I) x = g for the symmetric A0 = JᵀJ by its LDLᵀ factorisation (the lower triangle; half the
 * work of solve6's pivoted LU, no pivot search, no square roots), written once for the scalar (T double)
 * and the four-lane (T v4) types: PIVOT(s) is run on each pivot s (the scalar version returns 0 there when
 * it is not positive: the caller solves by LU then). */
#define LDLT6_SOLVE(T, A0, lam, g, x, PIVOT) do {                                   \
        T L_[6][6], D_[6], inv_[6], y_[6];                                          \
        UNROLL for (int j = 0; j < 6; j++) {                                        \
            T u_[6];   /* L[j][k] D[k] */                                           \
            T s_ = (A0)[j * 6 + j] + (lam);                                         \
            UNROLL for (int k = 0; k < j; k++) { u_[k] = L_[j][k] * D_[k]; s_ -= u_[k] * L_[j][k]; } \
            PIVOT(s_);                                                              \
            D_[j] = s_;                                                             \
            inv_[j] = 1.0 / s_;                                                     \
            UNROLL for (int i = j + 1; i < 6; i++) {                                \
                T t_ = (A0)[i * 6 + j];                                             \
                UNROLL for (int k = 0; k < j; k++) t_ -= L_[i][k] * u_[k];          \
                L_[i][j] = t_ * inv_[j];                                            \
            }                                                                       \
        }                                                                           \
        UNROLL for (int i = 0; i < 6; i++) {                                        \
            T t_ = (g)[i];                                                          \
            UNROLL for (int k = 0; k < i; k++) t_ -= L_[i][k] * y_[k];              \
            y_[i] = t_;                                                             \
        }                                                                           \
        UNROLL for (int i = 5; i >= 0; i--) {                                       \
            T t_ = y_[i] * inv_[i];                                                 \
            UNROLL for (int k = i + 1; k < 6; k++) t_ -= L_[k][i] * (x)[k];         \
            (x)[i] = t_;                                                            \
        }                                                                           \
    } while (0)

#define PIVOT_POSITIVE(s) if (!((s) > 0.0)) return 0

static int ldlt6(const double A0[36], double lam, const double g[6], double x[6])
{
    LDLT6_SOLVE(double, A0, lam, g, x, PIVOT_POSITIVE);
    return 1;
}

/* (A + λI) x = g; 0 when singular (the caller treats the step as rejected) */
static int damped_step(const double A0[36], const double g[6], double lam, double x[6])
{
    if (ldlt6(A0, lam, g, x)) {
        for (int i = 0; i < 6; i++)
            if (!isfinite(x[i])) return 0;
        return 1;
    }
    double A[36];
    memcpy(A, A0, sizeof A);
    memcpy(x, g, 6 * sizeof(double));
    for (int i = 0; i < 6; i++) A[i * 6 + i] += lam;
    if (!solve6(A, x)) return 0;
    for (int i = 0; i < 6; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

/* Levenberg–Marquardt from q0 (the port of calibrated._refine, one row): the damping μ starts at 0,
 * goes up by MU_UP (at least to MU_FIRST) after a rejected step, down by MU_DOWN after an accepted one;
 * the row stops at STOP, when μ reaches 1e3, or when its error did not drop below STALL_RATIO × its value
 * STALL_EVERY iterations before.  Returns the error size; q holds the best joints (not wrapped).
 * Most steps are rejected (72 % on random UR3 poses, mostly of branches that end without a solution):
 * the normal equations are formed once per accepted point and the trial point's Jacobian only when
 * it is accepted. */
static double refine_lm(const double *P, const double rt[4], const double tt[3], const double q0[6], double q[6])
{
    double r[4], t[3], e[6], J[36], A[36], g[6], qn[6], rn[4], tn[3], en[6], x[6], hc[6], hs[6], hcn[6], hsn[6];
    frames_t fn;
    int iters = (int)P[P_LM_ITER], every = (int)P[P_STALL_EVERY];
    double stop = P[P_STOP], lam = 0.0;
    if (every < 1) every = 1;
    memcpy(q, q0, 6 * sizeof(double));
    halves(q, hc, hs);
    poe_cs(P, hc, hs, r, t, J);
    double size = pose_err(rt, tt, r, t, e), snapshot = size;
    if (!(size > stop)) return size;
    normal_equations(J, e, A, g);
    for (int it = 0; it < iters; it++) {
        if (it && it % every == 0) {
            if (!(size <= P[P_STALL_RATIO] * snapshot)) break;
            snapshot = size;
        }
        double sn = INFINITY;
        if (damped_step(A, g, lam, x)) {
            for (int k = 0; k < 6; k++) qn[k] = q[k] + x[k];
            memcpy(hcn, hc, sizeof hc);
            memcpy(hsn, hs, sizeof hs);
            halves_step(x, hcn, hsn);
            poe_fr(P, hcn, hsn, rn, tn, &fn);
            sn = pose_err(rt, tt, rn, tn, en);
        }
        if (sn < size) {
            memcpy(q, qn, sizeof qn);
            memcpy(hc, hcn, sizeof hc);
            memcpy(hs, hsn, sizeof hs);
            memcpy(e, en, sizeof en);
            jacobian(P, &fn, tn, J);
            normal_equations(J, e, A, g);
            size = sn;
            lam = lam > 1e-12 ? lam * P[P_MU_DOWN] : 0.0;
        } else {
            lam = lam * P[P_MU_UP];
            if (lam < P[P_MU_FIRST]) lam = P[P_MU_FIRST];
        }
        if (!(size > stop) || !(lam < 1e3)) break;
    }
    return size;
}

/* The accepted result of the robust path from seed q0 on branch b: 1 and the wrapped joints in q with
 * their error in *res (FK of the wrapped joints at ACCURACY, the seed's branch, its layout); 0 with the
 * error in *res when not accepted; -1 when accepted but not of the branch's layout (the numpy path
 * accepts it, uses it as a solution until its final check, and drops it there: the caller does the same). */
/* the acceptance of a refined branch (the final check of calibrated.py): the wrapped joints q, whose
 * refinement ended at error size, reproduce the pose to ACCURACY (FK evaluated again on q) on the branch of
 * seed.  Returns 1 on branch b's layout, -1 off it, 0 when not accepted; *res is size, or the error of the
 * FK evaluated again when it passed. */
static int accepted(const double *P, const double rt[4], const double tt[3], const double seed[6],
                    const double q[6], int b, double size, double *res)
{
    double hc[6], hs[6], ls[3], lr[3], r[4], t[3], e[6];
    *res = size;
    if (!(size <= P[P_ACCURACY])) return 0;
    halves(seed, hc, hs);
    labels(P, seed, hc, hs, ls);
    halves(q, hc, hs);
    labels(P, q, hc, hs, lr);
    if (!branch_kept(P, ls, lr)) return 0;
    poe_cs(P, hc, hs, r, t, NULL);
    double fin = pose_err(rt, tt, r, t, e);
    if (!(fin <= P[P_ACCURACY])) return 0;
    *res = fin;
    return layout_ok(P, q, b) ? 1 : -1;
}

static int robust(const double *P, const double rt[4], const double tt[3], const double q0[6], int b,
                  double q[6], double *res)
{
    double size = refine_lm(P, rt, tt, q0, q);
    for (int k = 0; k < 6; k++) q[k] = wrapa(q[k]);
    return accepted(P, rt, tt, q0, q, b, size, res);
}

#if HAVE_LANES
/* ---- the robust path on four starts at once ----
 *
 * refine_lm in lockstep on four lanes, the same operations in the same order lane by lane (so the same
 * bits as one start at a time): the trial points' product of exponentials, pose errors and half-angle
 * steps, the Jacobians and normal equations of accepted points, and the LDLᵀ solves of the damped steps
 * run on the four; the accept/reject rule, the damping, the stall rule and the LU fallback of a solve
 * whose pivot is not positive (damped_step) stay per lane.  A lane that has stopped takes zero steps. */

/* ldlt6 on four lanes; ok[l] = 0 where a lane's pivot is not positive (the caller then uses damped_step) */
#define PIVOT_LANES(s) for (int l = 0; l < NL; l++) ok[l] &= (s)[l] > 0.0

ALWAYS void ldlt6_4(const v4 *A0, const v4 *lam, const v4 g[6], v4 x[6], int ok[NL])
{
    for (int l = 0; l < NL; l++) ok[l] = 1;
    LDLT6_SOLVE(v4, A0, *lam, g, x, PIVOT_LANES);
}

/* normal_equations on four lanes */
ALWAYS void normal_equations4(const v4 *J, const v4 e[6], v4 A[36], v4 g[6])
{
    for (int i = 0; i < 6; i++) {
        v4 bi = SPLAT(0.0);
        for (int k = 0; k < 6; k++) bi += J[k * 6 + i] * e[k];
        g[i] = bi;
        for (int j = 0; j <= i; j++) {
            v4 a = SPLAT(0.0);
            for (int k = 0; k < 6; k++) a += J[k * 6 + i] * J[k * 6 + j];
            A[i * 6 + j] = A[j * 6 + i] = a;
        }
    }
}

/* refine_lm from up to four starts q0[0..m-1]: q[l] and size[l] as refine_lm's joints and return value */
__attribute__((target("avx2")))
static void lm_lanes(const double *P, const double rt[4], const double tt[3], int m, const double *const *q0,
                     double (*q)[6], double *size)
{
    v4 hc[6], hs[6], r[4], t[3], e[6], J[36], rr[6][4], pt[6][3], A[36], g[6];
    v4 hcn[6], hsn[6], rn[4], tn[3], en[6], Jn[36], An[36], gn[6], x[6], lamv;
    double lam[NL], snapshot[NL], sn[NL];
    int run[NL];
    int iters = (int)P[P_LM_ITER], every = (int)P[P_STALL_EVERY];
    double stop = P[P_STOP];
    if (every < 1) every = 1;
    for (int l = 0; l < NL; l++) memcpy(q[l], q0[l < m ? l : 0], 6 * sizeof(double));
    for (int k = 0; k < 6; k++) {
        v4 h;
        for (int l = 0; l < NL; l++) h[l] = 0.5 * q[l][k];
        sincos4(&h, &hs[k], &hc[k]);
    }
    poe4(P, hc, hs, r, t, rr, pt);
    jacobian4(P, rr, pt, t, J);
    double sz[NL];
    pose_err4(rt, tt, r, t, e, sz);
    for (int l = 0; l < NL; l++) {
        size[l] = sz[l];
        snapshot[l] = sz[l];
        lam[l] = 0.0;
        run[l] = l < m && sz[l] > stop;
    }
    normal_equations4(J, e, A, g);
    for (int it = 0; it < iters; it++) {
        int any = 0;
        for (int l = 0; l < NL; l++) {
            if (run[l] && it && it % every == 0) {
                if (!(size[l] <= P[P_STALL_RATIO] * snapshot[l])) run[l] = 0;
                else snapshot[l] = size[l];
            }
            any |= run[l];
        }
        if (!any) break;
        int okd[NL], step[NL];
        for (int l = 0; l < NL; l++) lamv[l] = lam[l];
        ldlt6_4(A, &lamv, g, x, okd);
        for (int l = 0; l < NL; l++) {
            step[l] = 0;
            if (run[l]) {
                if (okd[l]) {
                    step[l] = 1;
                    for (int i = 0; i < 6; i++) step[l] &= isfinite(x[i][l]) != 0;
                } else {          /* damped_step: ldlt6 fails the same way, then LU */
                    double Al[36], gl[6], xl[6];
                    for (int k = 0; k < 36; k++) Al[k] = A[k][l];
                    for (int k = 0; k < 6; k++) gl[k] = g[k][l];
                    step[l] = damped_step(Al, gl, lam[l], xl);
                    for (int k = 0; k < 6; k++) x[k][l] = xl[k];
                }
            }
            if (!step[l]) for (int k = 0; k < 6; k++) x[k][l] = 0.0;
        }
        for (int k = 0; k < 6; k++) { hcn[k] = hc[k]; hsn[k] = hs[k]; }
        halves_step4(x, hcn, hsn);
        poe4(P, hcn, hsn, rn, tn, rr, pt);
        pose_err4(rt, tt, rn, tn, en, sn);
        int acc[NL], any_acc = 0;
        for (int l = 0; l < NL; l++) {
            acc[l] = 0;
            if (!run[l]) continue;
            double s_new = step[l] ? sn[l] : INFINITY;
            if (s_new < size[l]) {
                acc[l] = any_acc = 1;
                for (int k = 0; k < 6; k++) {
                    q[l][k] = q[l][k] + x[k][l];
                    hc[k][l] = hcn[k][l];
                    hs[k][l] = hsn[k][l];
                    e[k][l] = en[k][l];
                }
                size[l] = s_new;
                lam[l] = lam[l] > 1e-12 ? lam[l] * P[P_MU_DOWN] : 0.0;
            } else {
                lam[l] = lam[l] * P[P_MU_UP];
                if (lam[l] < P[P_MU_FIRST]) lam[l] = P[P_MU_FIRST];
            }
        }
        if (any_acc) {
            jacobian4(P, rr, pt, tn, Jn);
            normal_equations4(Jn, en, An, gn);
            for (int l = 0; l < NL; l++) {
                if (!acc[l]) continue;
                for (int k = 0; k < 36; k++) A[k][l] = An[k][l];
                for (int k = 0; k < 6; k++) g[k][l] = gn[k][l];
            }
        }
        for (int l = 0; l < NL; l++)
            if (run[l] && (!(size[l] > stop) || !(lam[l] < 1e3))) run[l] = 0;
    }
}
#endif /* HAVE_LANES */

/* robust for n starts (branches b[k]): ok[k], q[k], res[k] as robust's return value, joints and error; up
 * to four at a time by lm_lanes (the same bits) */
static void robust_many(const double *P, const double rt[4], const double tt[3], int n, const double *const *q0,
                        const int *b, double (*q)[6], double *res, int *ok)
{
    for (int g = 0; g < n; g += 4) {
        int m = n - g < 4 ? n - g : 4;
        double size[4];
#if HAVE_LANES
        if (m > 1 && lanes_ok && P[P_LANES] == NL) {
            double lq[NL][6];
            lm_lanes(P, rt, tt, m, q0 + g, lq, size);
            for (int k = 0; k < m; k++) memcpy(q[g + k], lq[k], sizeof lq[k]);
        } else
#endif
        for (int k = 0; k < m; k++) size[k] = refine_lm(P, rt, tt, q0[g + k], q[g + k]);
        for (int k = 0; k < m; k++) {
            for (int i = 0; i < 6; i++) q[g + k][i] = wrapa(q[g + k][i]);
            ok[g + k] = accepted(P, rt, tt, q0[g + k], q[g + k], b[g + k], size[k], &res[g + k]);
        }
    }
}

/* the wrist-flip retry's start from a solved partner's joints q: θ4 + π, −θ5, θ6 + π */
static void wrist_flip(const double q[6], double out[6])
{
    memcpy(out, q, 6 * sizeof(double));
    out[3] = wrapa(q[3] + PI_);
    out[4] = -q[4];
    out[5] = wrapa(q[5] + PI_);
}

/* calibrated._fold_mirror: joints q mirrored through the nominal arm's shoulder-wrist line (the other elbow
 * solution of the nominal planar arm: θ3 → −θ3, θ2 + 2φ, θ4 − 2φ + 2θ3, φ = atan2(a3 sin θ3, a2 + a3 cos θ3)) */
static void fold_mirror(const double *P, const double q[6], double out[6])
{
    double t3 = q[2], phi = atan2(P[P_A3] * sin(t3), P[P_A2] + P[P_A3] * cos(t3));
    memcpy(out, q, 6 * sizeof(double));
    out[1] = q[1] + 2.0 * phi;
    out[2] = -t3;
    out[3] = q[3] - 2.0 * phi + 2.0 * t3;
}

/* calibrated._polish from q0 (a stalled branch, seed the branch's seed): undamped Gauss–Newton steps that
 * may raise the error, the best iterate kept; 1 with the wrapped joints in q when they reproduce the pose
 * to ACCURACY on the seed's branch and layout, 0 when not, -1 when a Jacobian is singular (numpy's
 * pseudo-inverse step differs there from a solve: the pose is handed off).  *res: the best error. */
static int polish(const double *P, const double rt[4], const double tt[3], const double q0[6],
                  const double seed[6], int b, int steps, double q[6], double *res)
{
    double r[4], t[3], e[6], J[36], x[6], hc[6], hs[6], best_q[6];
    memcpy(q, q0, 6 * sizeof(double));
    halves(q, hc, hs);
    poe_cs(P, hc, hs, r, t, J);
    double size = pose_err(rt, tt, r, t, e), best = size;
    memcpy(best_q, q, sizeof best_q);
    for (int k = 0; k < steps; k++) {
        int finite = 1;
        for (int i = 0; i < 36; i++) finite &= isfinite(J[i]) != 0;
        for (int i = 0; i < 6; i++) finite &= isfinite(e[i]) != 0;
        memset(x, 0, sizeof x);
        if (finite) {
            memcpy(x, e, sizeof x);
            if (!solve6(J, x)) return -1;
        }
        for (int i = 0; i < 6; i++) q[i] += x[i];
        halves(q, hc, hs);
        poe_cs(P, hc, hs, r, t, J);
        size = pose_err(rt, tt, r, t, e);
        if (!(size < INFINITY)) size = INFINITY;
        if (size < best) { best = size; memcpy(best_q, q, sizeof best_q); }
        if (best <= P[P_STOP]) break;
    }
    for (int i = 0; i < 6; i++) q[i] = wrapa(best_q[i]);
    int ok = accepted(P, rt, tt, seed, q, b, best, res);
    if (ok < 0) *res = best;                       /* off the layout: not a solution here */
    return ok > 0;
}

/* calibrated._snapped_poses for θ1 branch i1: the target rotation turned about the flange origin so that
 * the nominal wrist is exactly singular (the flange axis onto the shoulder axis) */
static void snapped_rotation(const double *P, const double rt[4], const double tt[3], int i1, double out[4])
{
    double rw = rt[0], rx = rt[1], ry = rt[2], rz = rt[3], z[3];
    int iters = (int)P[P_SNAP_ITER];
    for (int it = 0; it < iters; it++) {
        double rr[4] = {rw, rx, ry, rz};
        rotv(rr, 0.0, 0.0, 1.0, z);
        double px = tt[0] - P[P_D6] * z[0], py = tt[1] - P[P_D6] * z[1];
        double rho = hypot(px, py), phi = atan2(py, px);
        double ratio = P[P_D4] / (rho > 0.0 ? rho : 1.0);
        if (ratio > 1.0) ratio = 1.0;
        else if (ratio < -1.0) ratio = -1.0;
        double asn = asin(ratio), t1 = i1 == 0 ? phi + asn : phi + PI_ - asn;
        double ax = sin(t1), ay = -cos(t1);
        if (ax * z[0] + ay * z[1] < 0.0) { ax = -ax; ay = -ay; }
        double w = 1.0 + z[0] * ax + z[1] * ay, ux = -z[2] * ay, uy = z[2] * ax, uz = z[0] * ay - z[1] * ax;
        double n = sqrt(w * w + ux * ux + uy * uy + uz * uz);
        w /= n; ux /= n; uy /= n; uz /= n;
        double nw = w * rw - ux * rx - uy * ry - uz * rz, nx = w * rx + ux * rw + uy * rz - uz * ry;
        double ny = w * ry - ux * rz + uy * rw + uz * rx, nz = w * rz + ux * ry - uy * rx + uz * rw;
        rw = nw; rx = nx; ry = ny; rz = nz;
    }
    out[0] = rw; out[1] = rx; out[2] = ry; out[3] = rz;
}

/* the flange pose (rt, tt) moved by one fallback (calibrated._fallback_poses: kind 0 scale, 1 push or 2 snap,
 * and its value) as rotation r2, translation t2 */
static void moved_pose(const double *P, double kind, double value, const double rt[4], const double tt[3],
                       double r2[4], double t2[3])
{
    memcpy(r2, rt, 4 * sizeof(double));
    memcpy(t2, tt, 3 * sizeof(double));
    if (kind == 0.0) {
        t2[0] = value * tt[0];
        t2[1] = value * tt[1];
        t2[2] = P[P_D1] + value * (tt[2] - P[P_D1]);
    } else if (kind == 1.0) {
        /* pushed away from the base axis along the nominal wrist point */
        double rw = rt[0], rx = rt[1], ry = rt[2], rz = rt[3];
        double qw = H_ * (rw + rx), qx = H_ * (rx - rw), qy = H_ * (ry - rz), qz = H_ * (ry + rz);
        double qq[4] = {qw, qx, qy, qz}, wv[3];
        rotv(qq, 0.0, 1.0, 0.0, wv);
        double px = tt[0] + P[P_D6] * wv[0], py = tt[1] + P[P_D6] * wv[1];
        double rh = hypot(px, py);
        if (!(rh > 0.0)) rh = 1.0;
        t2[0] = tt[0] + value * px / rh;
        t2[1] = tt[1] + value * py / rh;
    } else {
        snapped_rotation(P, rt, tt, (int)value, r2);
    }
}

/* the flange pose of fallback f (the table at P_FALL) */
static void fallback_pose(const double *P, const double rt[4], const double tt[3], int f, double r2[4], double t2[3])
{
    moved_pose(P, P[P_FALL + 2 * f], P[P_FALL + 2 * f + 1], rt, tt, r2, t2);
}

/* the flange pose of last-resort seed f (calibrated._LAST_RESORT: two fallbacks applied in turn; the table
 * follows the fallbacks: its length, then kind a, value a, kind b, value b for each) */
static void last_resort_pose(const double *P, const double rt[4], const double tt[3], int f, double r2[4], double t2[3])
{
    const double *L = P + P_FALL + 2 * (int)P[P_NFALL] + 1 + 4 * f;
    double r1[4], t1[3];
    moved_pose(P, L[0], L[1], rt, tt, r1, t1);
    moved_pose(P, L[2], L[3], r1, t1, r2, t2);
}

/* counts of the poses decided here: seeded branches refined, accepted by Newton, declared unreachable,
 * seeded by a fallback, finished by the robust path (from the seed, a family member, a flipped wrist, the
 * polish or a last-resort seed), robust results dropped by the final check (off the branch's layout); and
 * poses handed off by reason (WHY_SPECIAL, WHY_SINGULAR) */
typedef struct {
    long rows, fast, verdict, fallback, robust, dropped, h_special, h_singular;
    long exact;        /* of verdict: by the exact elbow geometry */
    long lanes;        /* of rows: refined by refine_lanes (four seeds at once) */
} stats_t;

#define BR_VERDICT 3   /* internal: declared unreachable early */

/* why a pose is handed off (calibrated_kernel.HANDOFF_REASONS) */
#define WHY_SPECIAL 1  /* a seed inside a nominal domain limit only by the tolerance (numpy verifies it by its FK) */
#define WHY_SINGULAR 2 /* a polish met a singular Jacobian (numpy's pseudo-inverse step differs there) */

/* calibrated._place_exact for one pose without any solution: the exact (wrapped) joints q[k] of n candidates
 * (those with cand[k], or all when cand is NULL), put in the column of their own configuration (later ones
 * win, as numpy's assignment) */
static void place_exact(const double *P, const double rt[4], const double tt[3], int n, double q[][6],
                        const double *size, const int *cand, signed char *status, double *sols, double *res)
{
    int any = 0;
    for (int b = 0; b < 8; b++) any |= status[b] == ST_VALID;
    if (any) return;
    int placed[8] = {0};
    double fin[8], at[8][6];
    for (int k = 0; k < n; k++) {
        if ((cand && !cand[k]) || !(size[k] <= P[P_ACCURACY])) continue;
        double hc[6], hs[6], l[3], r[4], t[3], e[6];
        halves(q[k], hc, hs);
        labels(P, q[k], hc, hs, l);
        poe_cs(P, hc, hs, r, t, NULL);
        double f = pose_err(rt, tt, r, t, e);
        if (!(f <= P[P_ACCURACY])) continue;     /* (numpy's final check would drop it) */
        int col = 4 * (l[2] < 0.0) + 2 * (l[1] < 0.0) + (l[0] < 0.0);
        placed[col] = 1;
        fin[col] = f;
        memcpy(at[col], q[k], sizeof at[col]);
    }
    for (int b = 0; b < 8; b++) {
        if (!placed[b]) continue;
        status[b] = ST_VALID;
        res[b] = fin[b];
        memcpy(sols + 6 * b, at[b], 6 * sizeof(double));
    }
}

/* ---- valley tracing (calibrated._held_lm, _weak_joint, _traced and the tracing part of _finish) ---- */

static inline double dot6(const double *a, const double *b)
{
    double s = 0.0;
    for (int i = 0; i < 6; i++) s += a[i] * b[i];
    return s;
}

/* the determinant of a 5×5 (row-major, overwritten), by LU with partial pivoting */
static double det5(double *A)
{
    double det = 1.0;
    for (int k = 0; k < 5; k++) {
        int p = k;
        for (int i = k + 1; i < 5; i++)
            if (fabs(A[i * 5 + k]) > fabs(A[p * 5 + k])) p = i;
        if (A[p * 5 + k] == 0.0) return 0.0;
        if (p != k) {
            for (int j = 0; j < 5; j++) { double t = A[k * 5 + j]; A[k * 5 + j] = A[p * 5 + j]; A[p * 5 + j] = t; }
            det = -det;
        }
        det *= A[k * 5 + k];
        for (int i = k + 1; i < 5; i++) {
            double f = A[i * 5 + k] / A[k * 5 + k];
            for (int j = k + 1; j < 5; j++) A[i * 5 + j] -= f * A[k * 5 + j];
        }
    }
    return det;
}

/* the unit left null vector u of the Jacobian J without its column h (six rows, five columns):
 * u_i = (−1)^i × the 5×5 minor without row i, normalised.  numpy takes the last left singular vector of J
 * with that column zeroed: the same vector up to its sign, which does not matter (the residual s = u·e is
 * oriented along the trace, and only its sign changes are used) */
static void left_null(const double *J, int h, double u[6])
{
    double n2 = 0.0;
    for (int i = 0; i < 6; i++) {
        double A[25];
        int k = 0;
        for (int r = 0; r < 6; r++) {
            if (r == i) continue;
            for (int c = 0; c < 6; c++)
                if (c != h) A[k++] = J[r * 6 + c];
        }
        u[i] = ((i & 1) ? -1.0 : 1.0) * det5(A);
        n2 += u[i] * u[i];
    }
    double n = sqrt(n2);
    if (n > 0.0)
        for (int i = 0; i < 6; i++) u[i] /= n;
}

/* calibrated._held_lm for one row: Levenberg–Marquardt on the five joints other than h (held at its value),
 * from q (updated in place); the error e, its size, and the left null vector u of the five-column Jacobian
 * (at the least-squares point e = s u, and s = u·e is zero exactly where the pose is reached) */
static void held_lm(const double *P, const double rt[4], const double tt[3], double q[6], int h, int iters,
                    double e[6], double *size, double u[6])
{
    double hc[6], hs[6], r[4], t[3], J[36], Jn[36], Jh[36], A[36], g[6], x[6], qn[6], rn[4], tn[3], en[6];
    halves(q, hc, hs);
    poe_cs(P, hc, hs, r, t, J);
    *size = pose_err(rt, tt, r, t, e);
    double e2 = dot6(e, e), lam = 1e-10;        /* numpy's first damping, floor and factor: 1e-10, 1e-12, 10 */
    for (int it = 0; it < iters; it++) {
        memcpy(Jh, J, sizeof Jh);
        for (int k = 0; k < 6; k++) Jh[k * 6 + h] = 0.0;
        normal_equations(Jh, e, A, g);
        A[h * 6 + h] += 1.0;
        for (int i = 0; i < 6; i++) A[i * 6 + i] += lam;
        memcpy(x, g, sizeof x);
        if (!solve6(A, x)) memset(x, 0, sizeof x);
        for (int k = 0; k < 6; k++) qn[k] = q[k] + (isfinite(x[k]) ? x[k] : 0.0);
        halves(qn, hc, hs);
        poe_cs(P, hc, hs, rn, tn, Jn);
        double sn = pose_err(rt, tt, rn, tn, en), en2 = dot6(en, en);
        if (en2 <= e2) {
            memcpy(q, qn, sizeof qn);
            memcpy(e, en, sizeof en);
            memcpy(J, Jn, sizeof Jn);
            *size = sn;
            e2 = en2;
            lam = fmax(lam * P[P_MU_DOWN], 1e-12);
        } else {
            lam *= 10.0;
        }
    }
    left_null(J, h, u);
}

/* the unit eigenvector of the smallest eigenvalue of a symmetric 6×6 A (overwritten): cyclic Jacobi */
static void smallest_eigenvector(double A[36], double v[6])
{
    double V[36] = {0};
    for (int i = 0; i < 6; i++) V[i * 6 + i] = 1.0;
    for (int sweep = 0; sweep < 60; sweep++) {
        double off = 0.0, diag = 0.0;
        for (int i = 0; i < 6; i++) {
            diag += A[i * 6 + i] * A[i * 6 + i];
            for (int j = i + 1; j < 6; j++) off += A[i * 6 + j] * A[i * 6 + j];
        }
        if (!(off > 1e-32 * diag)) break;
        for (int p = 0; p < 6; p++)
            for (int q = p + 1; q < 6; q++) {
                double apq = A[p * 6 + q];
                if (apq == 0.0) continue;
                double theta = (A[q * 6 + q] - A[p * 6 + p]) / (2.0 * apq);
                double t = (theta >= 0.0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                double c = 1.0 / sqrt(t * t + 1.0), sn = t * c;
                for (int k = 0; k < 6; k++) {     /* A ← Gᵀ A G */
                    double akp = A[k * 6 + p], akq = A[k * 6 + q];
                    A[k * 6 + p] = c * akp - sn * akq;
                    A[k * 6 + q] = sn * akp + c * akq;
                }
                for (int k = 0; k < 6; k++) {
                    double apk = A[p * 6 + k], aqk = A[q * 6 + k];
                    A[p * 6 + k] = c * apk - sn * aqk;
                    A[q * 6 + k] = sn * apk + c * aqk;
                }
                for (int k = 0; k < 6; k++) {
                    double vkp = V[k * 6 + p], vkq = V[k * 6 + q];
                    V[k * 6 + p] = c * vkp - sn * vkq;
                    V[k * 6 + q] = sn * vkp + c * vkq;
                }
            }
    }
    int m = 0;
    for (int i = 1; i < 6; i++)
        if (A[i * 6 + i] < A[m * 6 + m]) m = i;
    for (int k = 0; k < 6; k++) v[k] = V[k * 6 + m];
}

/* calibrated._weak_joint: θ6 (index 5) near the wrist singularity, else the joint with the largest share of
 * the weakest right singular vector of the Jacobian at q (the eigenvector of JᵀJ's smallest eigenvalue) */
static int weak_joint(const double *P, const double q[6])
{
    if (fabs(sin(q[4])) < P[P_WRIST_NEAR]) return 5;
    double hc[6], hs[6], r[4], t[3], J[36], A[36], g[6], e[6] = {0}, v[6];
    halves(q, hc, hs);
    poe_cs(P, hc, hs, r, t, J);
    normal_equations(J, e, A, g);
    smallest_eigenvector(A, v);
    int m = 0;
    double best = -1.0;
    for (int k = 0; k < 6; k++) {
        double a = isfinite(v[k]) ? fabs(v[k]) : 0.0;
        if (a > best) { best = a; m = k; }
    }
    return m;
}

typedef struct {
    double q[6];
    int row;
} cand_t;

/* calibrated._traced for the n rows (failed branches) of one pose, from start[k]: candidate joints in numpy's
 * order (the local minima of |s| along the traces, by step, direction and row; then the brackets of the sign
 * changes, likewise), unpolished.  Returns their number (at most max), written to out. */
static int traced(const double *P, const double rt[4], const double tt[3], int n, double (*start)[6],
                  cand_t *out, int max)
{
    int half = (int)P[P_TRACE_STEPS] / 2, K = half + 1, inner = (int)P[P_TRACE_INNER], nc = 0;
    double hstep = TWO_PI_ / P[P_TRACE_STEPS];
    int held[8];
    /* the trace points: qs, s and the error size, [k][direction][row] */
    double (*qs)[2][8][6] = malloc(sizeof(double[2][8][6]) * K);
    double (*ss)[2][8] = malloc(sizeof(double[2][8]) * K), (*zs)[2][8] = malloc(sizeof(double[2][8]) * K);
    if (!qs || !ss || !zs) { free(qs); free(ss); free(zs); return 0; }
    for (int j = 0; j < n; j++) held[j] = weak_joint(P, start[j]);
    for (int d = 0; d < 2; d++)
        for (int j = 0; j < n; j++) {
            double q[6], e[6], z, u[6], un[6];
            memcpy(q, start[j], sizeof q);
            held_lm(P, rt, tt, q, held[j], 3 * inner, e, &z, u);
            memcpy(qs[0][d][j], q, sizeof q);
            ss[0][d][j] = dot6(u, e);
            zs[0][d][j] = z;
            for (int k = 1; k < K; k++) {
                q[held[j]] += d ? -hstep : hstep;
                held_lm(P, rt, tt, q, held[j], inner, e, &z, un);
                if (dot6(un, u) < 0.0)
                    for (int i = 0; i < 6; i++) un[i] = -un[i];
                memcpy(u, un, sizeof u);
                memcpy(qs[k][d][j], q, sizeof q);
                ss[k][d][j] = dot6(u, e);
                zs[k][d][j] = z;
            }
        }
    double lim = P[P_TRACE_RES];
    /* local minima of |s| inside the trace, close to the pose */
    for (int k = 1; k + 1 < K; k++)
        for (int d = 0; d < 2; d++)
            for (int j = 0; j < n; j++) {
                double a = fabs(ss[k][d][j]);
                if (a <= fabs(ss[k - 1][d][j]) && a <= fabs(ss[k + 1][d][j]) && zs[k][d][j] < lim && nc < max) {
                    memcpy(out[nc].q, qs[k][d][j], sizeof out[nc].q);
                    out[nc++].row = j;
                }
            }
    /* sign changes between two points close to the pose: bracketed on the held joint (Illinois regula falsi) */
    for (int k = 0; k + 1 < K; k++)
        for (int d = 0; d < 2; d++)
            for (int j = 0; j < n; j++) {
                double sa = ss[k][d][j], sb = ss[k + 1][d][j];
                int sga = (sa > 0.0) - (sa < 0.0), sgb = (sb > 0.0) - (sb < 0.0);
                if (sga == sgb || !(zs[k][d][j] < lim) || !(zs[k + 1][d][j] < lim) || nc >= max) continue;
                int H = held[j], side = 0;
                double a[6], b[6], qm[6], ea[6], za, ua[6];
                memcpy(a, qs[k][d][j], sizeof a);
                memcpy(b, qs[k + 1][d][j], sizeof b);
                memcpy(qm, a, sizeof qm);
                {
                    double tmp[6];
                    memcpy(tmp, a, sizeof tmp);
                    held_lm(P, rt, tt, tmp, H, 0, ea, &za, ua);
                }
                if (dot6(ua, ea) * sa < 0.0)
                    for (int i = 0; i < 6; i++) ua[i] = -ua[i];
                for (int it = 0; it < (int)P[P_TRACE_ROOT]; it++) {
                    double ta = a[H], tb = b[H], tm = ta - sa * (tb - ta) / (sb - sa);
                    if (!(isfinite(tm) && (tm - ta) * (tm - tb) <= 0.0)) tm = 0.5 * (ta + tb);
                    double qa[6], em[6], zm, um[6];
                    memcpy(qa, fabs(sa) <= fabs(sb) ? a : b, sizeof qa);
                    qa[H] = tm;
                    held_lm(P, rt, tt, qa, H, inner, em, &zm, um);
                    double sm = (dot6(um, ua) < 0.0 ? -1.0 : 1.0) * dot6(um, em);
                    int sgm = (sm > 0.0) - (sm < 0.0), sgs = (sa > 0.0) - (sa < 0.0), left = sgm == sgs;
                    if (left && side == 1) sb *= 0.5;
                    if (!left && side == -1) sa *= 0.5;
                    side = left ? 1 : -1;
                    if (left) { memcpy(a, qa, sizeof a); sa = sm; }
                    else { memcpy(b, qa, sizeof b); sb = sm; }
                    memcpy(qm, qa, sizeof qm);
                    if (!(zm > P[P_STOP] && fabs(tb - ta) > 1e-15)) break;
                }
                memcpy(out[nc].q, qm, sizeof out[nc].q);
                out[nc++].row = j;
            }
    free(qs); free(ss); free(zs);
    return nc;
}

/* the tracing part of calibrated._finish for one pose: the n failed branches rows[k], traced from start[k]
 * (their configuration is seed[k]'s); the candidates are polished, an accepted one nearest to its start
 * becomes its branch's solution, and the exact ones are placed on their own configuration when the pose
 * still has no solution.  Returns 0, or WHY_SINGULAR when a polish meets a singular Jacobian. */
static int finish_traced(const double *P, const double rt[4], const double tt[3], int n, const int *rows,
                         double (*start)[6], double (*seed)[6], signed char *status, double *sols, double *res)
{
    if (n <= 0) return 0;
    int max = 8 * 4 * ((int)P[P_TRACE_STEPS] / 2 + 1);
    cand_t *cand = malloc(sizeof(cand_t) * max);
    double (*cq)[6] = malloc(sizeof(double[6]) * max), *cz = malloc(sizeof(double) * max);
    int *ok = malloc(sizeof(int) * max), why = 0;
    if (!cand || !cq || !cz || !ok) { free(cand); free(cq); free(cz); free(ok); return WHY_SINGULAR; }
    int nc = traced(P, rt, tt, n, start, cand, max);
    for (int c = 0; c < nc && !why; c++) {
        int k = cand[c].row, b = rows[k];
        ok[c] = polish(P, rt, tt, cand[c].q, seed[k], b, (int)P[P_TRACE_POLISH], cq[c], &cz[c]);
        if (ok[c] < 0) why = WHY_SINGULAR;
        else if (cz[c] < res[b]) res[b] = cz[c];
    }
    if (!why) {
        for (int k = 0; k < n; k++) {
            int pick = -1;
            double best = INFINITY;
            for (int c = 0; c < nc; c++) {
                if (cand[c].row != k || ok[c] != 1) continue;
                double dist = 0.0;
                for (int i = 0; i < 6; i++) dist = fmax(dist, fabs(wrapa(cq[c][i] - start[k][i])));
                if (dist < best) { best = dist; pick = c; }
            }
            if (pick >= 0) {
                status[rows[k]] = ST_VALID;
                memcpy(sols + 6 * rows[k], cq[pick], sizeof cq[pick]);
            }
        }
        place_exact(P, rt, tt, nc, cq, cz, NULL, status, sols, res);
    }
    free(cand); free(cq); free(cz); free(ok);
    return why;
}

/* calibrated._last_resort for a pose without any solution: for each last-resort seed in turn, while the pose
 * still has none, the nominal IK of the moved pose seeds the branches it reaches; each is refined by the
 * robust path (kept on the seed's branch and layout), a failure is polished from where it stopped and, with
 * trace, traced when the polish stalls within TRACE_RES (_finish with trace "all"); then an exact result of
 * the robust path on another configuration is placed in its own column.  Returns 0, or the reason
 * (WHY_SPECIAL, WHY_SINGULAR) the numpy path must decide; *traceable is set when a polished failure is
 * within TRACE_RES (without trace: the numpy path would trace it if the pose has no solution even then). */
static int last_resort(const double *P, const double rt[4], const double tt[3], double ref6, int trace,
                       signed char *status, double *sols, double *res, long *robust_count, int *traceable)
{
    int nlast = (int)P[P_FALL + 2 * (int)P[P_NFALL]];
    for (int f = 0; f < nlast; f++) {
        int any = 0;
        for (int b = 0; b < 8; b++) any |= status[b] == ST_VALID;
        if (any) return 0;
        double r2[4], t2[3];
        last_resort_pose(P, rt, tt, f, r2, t2);
        nominal_t nom;
        nominal_ik(P, r2, t2, ref6, &nom);
        for (int b = 0; b < 8; b++)
            if (nom.status[b] == ST_HANDOFF) return WHY_SPECIAL;
        double q[8][6], size[8], start[8][6], seed[8][6];
        int tried[8] = {0}, rows[8], nt = 0;
        for (int b = 0; b < 8; b++) {
            if (nom.status[b] != ST_VALID) continue;
            tried[b] = 1;
            int ok = robust(P, rt, tt, nom.q[b], b, q[b], &size[b]);
            if (size[b] < res[b]) res[b] = size[b];
            if (ok > 0) {
                status[b] = ST_VALID;
                res[b] = size[b];
                memcpy(sols + 6 * b, q[b], sizeof q[b]);
                (*robust_count)++;
                continue;
            }
            double qp[6], sp;
            int okp = polish(P, rt, tt, q[b], nom.q[b], b, (int)P[P_POLISH_STEPS], qp, &sp);
            if (okp < 0) return WHY_SINGULAR;
            if (sp < res[b]) res[b] = sp;
            if (okp) {
                status[b] = ST_VALID;
                memcpy(sols + 6 * b, qp, sizeof qp);
                (*robust_count)++;
            } else if (sp <= P[P_TRACE_RES]) {
                *traceable = 1;
                rows[nt] = b;
                memcpy(start[nt], qp, sizeof qp);
                memcpy(seed[nt], nom.q[b], sizeof seed[nt]);
                nt++;
            }
        }
        if (trace) {
            int why = finish_traced(P, rt, tt, nt, rows, start, seed, status, sols, res);
            if (why) return why;
        }
        place_exact(P, rt, tt, 8, q, size, tried, status, sols, res);
    }
    return 0;
}

/* One pose: writes sols (8×6), status (8), res (8).  Returns 1 when the pose is handed off. */
static int solve_pose(const double *P, const double c[8], const double *ref, double *sols, signed char *status,
                      double *res, stats_t *stats)
{
    double ref6 = ref ? ref[5] : NAN;
    double n2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3];
    int fin = 1;
    for (int k = 0; k < 8; k++) fin &= isfinite(c[k]) != 0;
    for (int b = 0; b < 8; b++) {
        status[b] = ST_NONE;
        res[b] = INFINITY;
        for (int k = 0; k < 6; k++) sols[b * 6 + k] = NAN;
    }
    if (!fin || !(n2 > 0.0)) return 0;  /* as the numpy path: no seed, no solution */
    double inv = 1.0 / sqrt(n2);
    double rt[4] = {c[0] * inv, c[1] * inv, c[2] * inv, c[3] * inv};
    double dw = c[4] * inv, dx = c[5] * inv, dy = c[6] * inv, dz = c[7] * inv;
    double rw = rt[0], rx = rt[1], ry = rt[2], rz = rt[3];
    double tt[3] = {2.0 * (-dw * rx + dx * rw - dy * rz + dz * ry),
                    2.0 * (-dw * ry + dx * rz + dy * rw - dz * rx),
                    2.0 * (-dw * rz - dx * ry + dy * rx + dz * rw)};
    if (!(isfinite(tt[0]) && isfinite(tt[1]) && isfinite(tt[2]))) return 0;
    nominal_t nom;
    nominal_ik(P, rt, tt, ref6, &nom);
    for (int b = 0; b < 8; b++)
        if (nom.status[b] == ST_HANDOFF) {
            for (int k = 0; k < 8; k++) status[k] = ST_HANDOFF;
            stats->h_special++;
            return 1;
        }
    if (nom.cylinder) {
        /* inside the shoulder cylinder: unreachable when by more than the wrist point can move (exact: the
         * distance from the base axis is 1-Lipschitz in the wrist point, no linearisation, no factor) */
        double d5v = P[P_DELTA_P] + 2.0 * P[P_DELTA_Q] * P[P_D6];
        if (nom.viol[0] > d5v) {
            for (int b = 0; b < 8; b++) status[b] = ST_VERDICT;
            stats->verdict += 8;
            return 0;
        }
        /* within that: every branch gets the fallback seeds (no verdict), as in numpy */
    }
    /* the exact elbow verdict, where the nominal model misses a branch */
    int geo[8] = {0};
    int open_nominal = 0;
    for (int b = 0; b < 8; b++) open_nominal |= nom.status[b] != ST_VALID;
    if (open_nominal && elbow_verdict(P, rt, tt, &nom, geo)) {
        int all = 1;
        for (int b = 0; b < 8; b++) all &= geo[b];
        if (all) {   /* no θ1 reaches the wrist: no solution at all */
            for (int b = 0; b < 8; b++) status[b] = ST_VERDICT;
            stats->verdict += 8;
            stats->exact += 8;
            return 0;
        }
    }
    stats_t n = {0};                /* counted only when the pose is decided here */
    int nfall = (int)P[P_NFALL];
    nominal_t fnom[16];
    int fdone[16] = {0}, seeded[8] = {0}, kind[8], prov[8] = {0};
    double seeds[8][6], stalled[8][6];   /* the seed, and where the first refinement stopped (wrapped) */
    double first[8];                     /* the error where the first refinement stopped */
    int refined[8] = {0};                /* the first refinement was the robust path's */
    if (nfall > 16) nfall = 16;
    int handoff = 0;
    /* 1. seeds (nominal, else the fallbacks in order), the early verdict, Newton, then the robust path */
    for (int b = 0; b < 8 && !handoff; b++) {
        const double *seed = NULL;
        kind[b] = ST_NONE;
        if (nom.status[b] == ST_VALID) {
            seed = nom.q[b];
        } else {
            if (geo[b] || (!nom.cylinder && nom.viol[b] > verdict_margin(P, &nom, b >> 2))) {
                n.verdict++;
                n.exact += geo[b];
                kind[b] = BR_VERDICT;
                status[b] = ST_VERDICT;
                continue;  /* residual inf: unreachable on the calibrated model */
            }
            for (int f = 0; f < nfall && !seed && !handoff; f++) {
                if (!fdone[f]) {
                    double r2[4], t2[3];
                    fallback_pose(P, rt, tt, f, r2, t2);
                    nominal_ik(P, r2, t2, ref6, &fnom[f]);
                    fdone[f] = 1;
                }
                int st = fnom[f].status[b];
                if (st == ST_VALID) seed = fnom[f].q[b];
                else if (st == ST_HANDOFF) handoff = WHY_SPECIAL;
            }
            if (handoff) break;
            if (!seed) continue;   /* no seed: as in numpy, only the wrist flip below may still solve it */
            n.fallback++;
        }
        seeded[b] = 1;
        memcpy(seeds[b], seed, sizeof seeds[b]);
        n.rows++;
    }
    /* Newton on the seeded branches, four at a time (refine_lanes; refine alone for a single one, or for the
     * chord variant), then the robust path where it fails */
    int list[8], nl = 0, fok[8] = {0};
    double fq[8][6], frs[8];
    for (int b = 0; b < 8 && !handoff; b++)
        if (seeded[b]) list[nl++] = b;
    for (int g = 0; g < nl; g += 4) {
        int m = nl - g < 4 ? nl - g : 4;
#if HAVE_LANES
        if (m > 1 && lanes_ok && (int)P[P_JAC_EVERY] == 1 && P[P_LANES] == NL) {
            const double *src[NL];
            double lq[NL][6];
            for (int k = 0; k < m; k++) src[k] = seeds[list[g + k]];
            refine_lanes(P, rt, tt, m, src, list + g, lq, frs + g, fok + g);
            n.lanes += m;
            for (int k = 0; k < m; k++) memcpy(fq[g + k], lq[k], sizeof lq[k]);
            continue;
        }
#endif
        for (int k = g; k < g + m; k++) fok[k] = refine(P, rt, tt, seeds[list[k]], list[k], fq[k], &frs[k]);
    }
    /* the robust path for the seeds Newton did not finish, four at a time (robust_many); beside them the
     * wrist-flip retries of stage 3 that such a branch gets if it is still failing then and its flip
     * partner is one Newton solved (the same start: the partner's solution, flipped), so that they share
     * the lanes: stage 3 uses such a result only where it would run the retry itself */
    int nr = 0, rb[16] = {0}, rok[16], rk[8] = {0}, kof[8], spec[8];
    const double *rseed[16] = {0};
    double rq[16][6], rres[16], fstart[8][6];
    for (int b = 0; b < 8; b++) kof[b] = spec[b] = -1;
    for (int k = 0; k < nl; k++) {
        kof[list[k]] = k;
        if (!fok[k]) { rk[k] = nr; rb[nr] = list[k]; rseed[nr] = seeds[list[k]]; nr++; }
    }
    for (int k = 0; k < nl && lanes_ok && P[P_LANES] == 4; k++) {   /* (one at a time: no sharing to gain) */
        int b = list[k], kp = kof[b ^ 2];
        if (fok[k] || kp < 0 || !fok[kp]) continue;
        double *src = fstart[b];
        wrist_flip(fq[kp], src);
        spec[b] = nr;
        rb[nr] = b;
        rseed[nr] = src;
        nr++;
    }
    robust_many(P, rt, tt, nr, rseed, rb, rq, rres, rok);
    for (int k = 0; k < nl; k++) {
        int b = list[k];
        double q[6], rs = frs[k];
        memcpy(q, fq[k], sizeof q);
        if (fok[k]) {
            n.fast++;
        } else {
            int ok = rok[rk[k]];
            rs = rres[rk[k]];
            memcpy(q, rq[rk[k]], sizeof q);
            memcpy(stalled[b], q, sizeof q);
            first[b] = rs;
            refined[b] = 1;
            if (!ok) { res[b] = rs; continue; }
            /* off the branch's layout: valid for what follows (a flip partner, "has a solution"), then
             * dropped by the final check, as in numpy */
            if (ok < 0) prov[b] = 1;
            else n.robust++;
        }
        status[b] = ST_VALID;
        res[b] = rs;
        memcpy(sols + 6 * b, q, sizeof q);
    }
    /* 2. a failed branch near the wrist singularity (the pose within BRANCH_BAND of its snapped one):
     * restarted from the best of P_FAMILY members of the nominal singular family (the nominal IK of the
     * snapped pose, θ6 from references spread over the turn), by the robust path, as in numpy */
    double snapped[2][4];
    int have_snap[2] = {0, 0}, restart[8] = {0};
    for (int b = 0; b < 8; b++) {
        if (status[b] == ST_VALID || kind[b] == BR_VERDICT) continue;   /* (a provisional branch is valid) */
        int i1 = b >> 2;
        if (!have_snap[i1]) { snapped_rotation(P, rt, tt, i1, snapped[i1]); have_snap[i1] = 1; }
        double dev = fabs(snapped[i1][0] * rt[0] + snapped[i1][1] * rt[1] + snapped[i1][2] * rt[2]
                          + snapped[i1][3] * rt[3]);
        if (dev > 1.0) dev = 1.0;
        restart[b] = acos(dev) * 2.0 < P[P_BAND];
    }
    int ksamp = (int)P[P_FAMILY];
    for (int b = 0; b < 8 && !handoff; b++) {
        if (!restart[b]) continue;
        double best = INFINITY, start[6];
        for (int k = 0; k < ksamp; k++) {
            nominal_t fam;
            nominal_ik(P, snapped[b >> 2], tt, k * (TWO_PI_ / ksamp) - PI_, &fam);
            if (fam.status[b] == ST_HANDOFF) { handoff = WHY_SPECIAL; break; }
            if (fam.status[b] != ST_VALID) continue;
            double hc[6], hs[6], r[4], t[3], e[6];
            halves(fam.q[b], hc, hs);
            poe_cs(P, hc, hs, r, t, NULL);
            double sz = pose_err(rt, tt, r, t, e);
            if (sz < best) { best = sz; memcpy(start, fam.q[b], sizeof start); }
        }
        if (handoff || !(best < INFINITY)) continue;
        double q[6], rs;
        int ok = robust(P, rt, tt, start, b, q, &rs);
        if (rs < res[b]) res[b] = rs;
        if (!ok) continue;
        if (ok < 0) prov[b] = 1;
        else n.robust++;
        status[b] = ST_VALID;
        memcpy(sols + 6 * b, q, sizeof q);
    }
    /* 3. a failed branch whose wrist-flipped partner is solved: the robust path from the partner, flipped */
    if (!handoff) {
        int flip[8] = {0};
        for (int b = 0; b < 8; b++)
            flip[b] = status[b] != ST_VALID && kind[b] != BR_VERDICT && status[b ^ 2] == ST_VALID;
        /* (independent: a flipped branch's partner is solved, so it is not flipped itself) */
        int nf = 0, fb[8] = {0}, fok2[8], fk[8];
        double fsrc[8][6], fq2[8][6], frs2[8];
        const double *fptr[8] = {0};
        for (int b = 0; b < 8; b++) {
            if (!flip[b] || spec[b] >= 0) continue;      /* (started in stage 1) */
            fk[b] = nf;
            double *src = fsrc[nf];
            wrist_flip(sols + 6 * (b ^ 2), src);
            fptr[nf] = src;
            fb[nf++] = b;
        }
        robust_many(P, rt, tt, nf, fptr, fb, fq2, frs2, fok2);
        for (int b = 0; b < 8 && !handoff; b++) {
            if (!flip[b]) continue;
            int i = spec[b], ok = i >= 0 ? rok[i] : fok2[fk[b]];
            double *q = i >= 0 ? rq[i] : fq2[fk[b]], rs = i >= 0 ? rres[i] : frs2[fk[b]];
            if (rs < res[b]) res[b] = rs;
            if (ok > 0) {
                n.robust++;
                status[b] = ST_VALID;
                res[b] = rs;
                memcpy(sols + 6 * b, q, 6 * sizeof(double));
            }
        }
    }
    /* 4. calibrated._finish: a seeded branch that stalled close to a solution (or any, in a pose without
     * one yet) is polished from where its first refinement stopped; what is then still failing in a pose
     * without any solution would be traced (numpy), and such a pose would get the last-resort seeds: hand off */
    if (!handoff) {
        int any = 0, open = 0, polished[8] = {0}, okp[8] = {0};
        double sp[8], polq[8][6];
        for (int b = 0; b < 8; b++) {
            any |= status[b] == ST_VALID;
            open |= kind[b] != BR_VERDICT;
        }
        for (int b = 0; b < 8 && !handoff; b++) {
            if (status[b] == ST_VALID || !seeded[b] || !(res[b] <= P[P_TRACE_RES])) continue;
            if (!((res[b] > P[P_ACCURACY] && res[b] <= P[P_POLISH_RES]) || !any)) continue;
            double q[6];
            int ok = polish(P, rt, tt, stalled[b], seeds[b], b, (int)P[P_POLISH_STEPS], q, &sp[b]);
            if (ok < 0) { handoff = WHY_SINGULAR; break; }
            memcpy(polq[b], q, sizeof q);
            polished[b] = 1;
            if (sp[b] < res[b]) res[b] = sp[b];
            if (ok) {
                okp[b] = 1;
                n.robust++;
                status[b] = ST_VALID;
                memcpy(sols + 6 * b, q, sizeof q);
            }
        }
        /* calibrated._place_elbow: a branch whose first refinement reached an exact solution of its own arm
         * and wrist but of the other elbow, when neither elbow column is solved: that solution in the other
         * elbow's column */
        int solved0[8], cross[8] = {0};
        double crossres[8];
        for (int b = 0; b < 8; b++) solved0[b] = status[b] == ST_VALID && !prov[b];
        for (int b = 0; b < 8; b++) {
            if (solved0[b] || solved0[b ^ 1] || !refined[b] || !(first[b] <= P[P_ACCURACY])) continue;
            if (layout_ok(P, stalled[b], b) || !layout_ok(P, stalled[b], b ^ 1)) continue;
            double hc[6], hs[6], ls[3], lr[3], r[4], t[3], e[6];
            halves(seeds[b], hc, hs);
            labels(P, seeds[b], hc, hs, ls);
            halves(stalled[b], hc, hs);
            labels(P, stalled[b], hc, hs, lr);
            if (!labels_kept(P, ls, lr, 1)) continue;
            poe_cs(P, hc, hs, r, t, NULL);
            crossres[b] = pose_err(rt, tt, r, t, e);
            cross[b] = crossres[b] <= P[P_ACCURACY];   /* (numpy's final check would drop it) */
        }
        for (int b = 0; b < 8; b++) {
            if (!cross[b]) continue;
            int t = b ^ 1;
            memcpy(sols + 6 * t, stalled[b], 6 * sizeof(double));
            res[t] = crossres[b];
            status[t] = ST_VALID;
            prov[t] = 0;
            n.robust++;
        }
        /* calibrated._refine_mirrored: a failed (or provisional) branch whose elbow partner is solved on its
         * layout, from the partner's solution mirrored; a distinct exact result on this branch's layout
         * takes it, one on the partner's side takes the partner's column, whose solution moves here */
        int solved[8];
        for (int b = 0; b < 8; b++) solved[b] = status[b] == ST_VALID && !prov[b];
        for (int b = 0; b < 8 && !handoff; b++) {
            if (solved[b] || !solved[b ^ 1] || kind[b] == BR_VERDICT) continue;
            double src[6], start[6], q[6], rs;
            memcpy(src, sols + 6 * (b ^ 1), sizeof src);
            fold_mirror(P, src, start);
            int ok = robust(P, rt, tt, start, b, q, &rs);
            if (!ok) continue;
            double apart = 0.0;
            for (int k = 0; k < 6; k++) apart = fmax(apart, fabs(wrapa(q[k] - src[k])));
            if (!(apart > 1e-9)) continue;
            if (ok > 0) {
                memcpy(sols + 6 * b, q, sizeof q);
                res[b] = rs;
            } else if (layout_ok(P, q, b ^ 1) && layout_ok(P, src, b)) {
                memcpy(sols + 6 * b, src, sizeof src);
                res[b] = res[b ^ 1];
                memcpy(sols + 6 * (b ^ 1), q, sizeof q);
                res[b ^ 1] = rs;
            } else {
                continue;
            }
            status[b] = ST_VALID;
            prov[b] = 0;
            n.robust++;
        }
        int now = 0, traceable = 0, rows[8], nt = 0;
        double start[8][6], seed[8][6];
        for (int b = 0; b < 8; b++) now |= status[b] == ST_VALID;
        for (int b = 0; b < 8; b++)
            if (polished[b] && !okp[b] && sp[b] <= P[P_TRACE_RES]) {
                traceable = 1;
                rows[nt] = b;
                memcpy(start[nt], polq[b], sizeof start[nt]);
                memcpy(seed[nt], seeds[b], sizeof seed[nt]);
                nt++;
            }
        /* 5. a pose without any solution: the last-resort seeds (calibrated._last_resort, refined and polished);
         * without a solution even then, the stalled branches of the first refinement are traced along their
         * valleys, then the last-resort seeds are tried again with their failures traced too.  (With no
         * branch to trace that second pass would repeat the first exactly.)  Last, an exact result of the
         * first refinement on another configuration is placed in its own column. */
        if (!handoff && !now && open) {
            handoff = last_resort(P, rt, tt, ref6, 0, status, sols, res, &n.robust, &traceable);
            for (int b = 0; b < 8; b++) now |= status[b] == ST_VALID;
            if (!handoff && !now && traceable) {
                handoff = finish_traced(P, rt, tt, nt, rows, start, seed, status, sols, res);
                for (int b = 0; b < 8; b++) now |= status[b] == ST_VALID;
                if (!handoff && !now)
                    handoff = last_resort(P, rt, tt, ref6, 1, status, sols, res, &n.robust, &traceable);
                for (int b = 0; b < 8; b++) now |= status[b] == ST_VALID;
            }
            if (!handoff && !now) place_exact(P, rt, tt, 8, stalled, first, refined, status, sols, res);
        }
    }
    /* 6. the final check: a provisional branch (off its layout) is not a solution; a pose left without one
     * gets those exact results in the columns of their own configurations (numpy's final check) */
    if (!handoff) {
        double provq[8][6];
        int any_prov = 0;
        for (int b = 0; b < 8; b++)
            if (prov[b]) {
                memcpy(provq[b], sols + 6 * b, sizeof provq[b]);
                status[b] = ST_NONE;
                n.dropped++;
                any_prov = 1;
            }
        if (any_prov) {
            double provres[8];
            memcpy(provres, res, sizeof provres);
            place_exact(P, rt, tt, 8, provq, provres, prov, status, sols, res);
        }
    }
    if (handoff) {
        if (handoff == WHY_SPECIAL) stats->h_special++;
        else stats->h_singular++;
        for (int b = 0; b < 8; b++) {
            status[b] = ST_HANDOFF;
            res[b] = INFINITY;
            for (int k = 0; k < 6; k++) sols[b * 6 + k] = NAN;
        }
        return 1;
    }
    for (int b = 0; b < 8; b++)
        if (status[b] != ST_VALID) for (int k = 0; k < 6; k++) sols[b * 6 + k] = NAN;
    stats->rows += n.rows;
    stats->fast += n.fast;
    stats->verdict += n.verdict;
    stats->exact += n.exact;
    stats->lanes += n.lanes;
    stats->fallback += n.fallback;
    stats->robust += n.robust;
    stats->dropped += n.dropped;
    return 0;
}

/* ---- the batch on several threads (poses are independent: the results do not depend on the split) ---- */

#define MAX_THREADS 8
#define BLOCK 16                  /* poses a thread takes at a time */
#define ROWS_PER_THREAD 64        /* fewer poses per thread than this: fewer threads */

typedef struct {
    const double *P, *c, *refs;
    double *sols, *res;
    signed char *status;
    Py_ssize_t n, *next;          /* the shared index of the next block */
    Py_ssize_t handed;
    stats_t st;
} work_t;

static void *work_main(void *arg)
{
    work_t *w = (work_t *)arg;
    for (;;) {
        Py_ssize_t lo = __atomic_fetch_add(w->next, BLOCK, __ATOMIC_RELAXED);
        if (lo >= w->n) break;
        Py_ssize_t hi = lo + BLOCK < w->n ? lo + BLOCK : w->n;
        for (Py_ssize_t i = lo; i < hi; i++)
            w->handed += solve_pose(w->P, w->c + 8 * i, w->refs ? w->refs + 6 * i : NULL, w->sols + 48 * i,
                                    w->status + 8 * i, w->res + 8 * i, &w->st);
    }
    return NULL;
}

/* threads to use: the request (0: the online CPUs), at most MAX_THREADS and one per ROWS_PER_THREAD poses */
static int thread_count(int want, Py_ssize_t n)
{
    if (want <= 0) {
        long cpus = sysconf(_SC_NPROCESSORS_ONLN);
        want = cpus > 0 ? (int)cpus : 1;
    }
    if (want > MAX_THREADS) want = MAX_THREADS;
    Py_ssize_t cap = n / ROWS_PER_THREAD;
    if (want > cap) want = cap > 0 ? (int)cap : 1;
    return want;
}

static void solve_all(work_t *base, int threads, stats_t *st, Py_ssize_t *handed)
{
    work_t w[MAX_THREADS];
    pthread_t tid[MAX_THREADS];
    int started[MAX_THREADS] = {0};
    Py_ssize_t next = 0;
    for (int k = 0; k < threads; k++) {
        w[k] = *base;
        w[k].next = &next;
        w[k].handed = 0;
        memset(&w[k].st, 0, sizeof w[k].st);
    }
    for (int k = 1; k < threads; k++) started[k] = pthread_create(&tid[k], NULL, work_main, &w[k]) == 0;
    work_main(&w[0]);            /* this thread works too; a thread that could not start is not waited for */
    for (int k = 1; k < threads; k++)
        if (started[k]) pthread_join(tid[k], NULL);
    memset(st, 0, sizeof *st);
    *handed = 0;
    for (int k = 0; k < threads; k++) {
        *handed += w[k].handed;
        st->rows += w[k].st.rows; st->fast += w[k].st.fast; st->verdict += w[k].st.verdict;
        st->fallback += w[k].st.fallback; st->robust += w[k].st.robust; st->dropped += w[k].st.dropped;
        st->h_special += w[k].st.h_special; st->h_singular += w[k].st.h_singular; st->exact += w[k].st.exact;
        st->lanes += w[k].st.lanes;
    }
}

/* ---- Python interface ---- */

static int get_buffer(PyObject *obj, Py_buffer *view, int writable, Py_ssize_t items, const char *name)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0)
        return -1;
    if (items >= 0 && view->len != items * view->itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd items, got %zd bytes", name, items, view->len);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static int check_format(Py_buffer *view, const char *fmt, const char *name)
{
    const char *f = view->format ? view->format : "B";
    if (f[0] == '@' || f[0] == '=' || f[0] == '<') f++;
    if (strcmp(f, fmt) != 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected format '%s', got '%s'", name, fmt, f);
        return -1;
    }
    return 0;
}

/* the parameter vector holds its fallback and last-resort tables whole (count 8-byte items) */
static int params_complete(const double *P, Py_ssize_t count)
{
    if (count < P_MIN + 1) return 0;
    Py_ssize_t nfall = (Py_ssize_t)P[P_NFALL], at = P_FALL + 2 * nfall;
    if (nfall < 0 || nfall > 16 || at + 1 > count) return 0;
    Py_ssize_t nlast = (Py_ssize_t)P[at];
    return nlast >= 0 && at + 1 + 4 * nlast <= count;
}

PyDoc_STRVAR(solve_doc,
"solve(params, poses, sols, status, res, refs=None, threads=0) -> (handoff, counts)\n\n"
"params: float64 parameter vector (ur3dq.calibrated_kernel); poses: float64 (N*8);\n"
"sols: writable float64 (N*8*6); status: writable int8 (N*8), 0 valid, 1 none, 2 handoff,\n"
"3 none by the early verdict;\n"
"res: writable float64 (N*8); refs: None or float64 (N*6), the reference joints (θ6 of a singular wrist);\n"
"threads: how many (0: one per online CPU, at most 8 and one per 64 poses; the results do not depend on it).\n"
"Returns the number of poses handed off and the counts (rows, fast,\n"
"verdict, fallback, robust, dropped off their layout; handoff special, singular).");

static PyObject *calik_solve(PyObject *self, PyObject *args)
{
    PyObject *po, *co, *so, *sto, *ro, *fo = Py_None;
    int want = 0;
    if (!PyArg_ParseTuple(args, "OOOOO|Oi", &po, &co, &so, &sto, &ro, &fo, &want)) return NULL;
    Py_buffer pv, cv, sv, stv, rv, fv;
    if (get_buffer(po, &pv, 0, -1, "params") < 0) return NULL;
    if (check_format(&pv, "d", "params") < 0 || pv.len / 8 < P_MIN) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "params: too short");
        PyBuffer_Release(&pv);
        return NULL;
    }
    const double *P = (const double *)pv.buf;
    if (!params_complete(P, pv.len / 8)) {
        PyErr_SetString(PyExc_ValueError, "params: fallback or last-resort table truncated");
        PyBuffer_Release(&pv);
        return NULL;
    }
    if (get_buffer(co, &cv, 0, -1, "poses") < 0) { PyBuffer_Release(&pv); return NULL; }
    if (check_format(&cv, "d", "poses") < 0 || cv.len % 64 != 0) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "poses: expected a multiple of 8 float64");
        PyBuffer_Release(&pv); PyBuffer_Release(&cv);
        return NULL;
    }
    Py_ssize_t n = cv.len / 64;
    if (get_buffer(so, &sv, 1, n * 48, "sols") < 0) { PyBuffer_Release(&pv); PyBuffer_Release(&cv); return NULL; }
    if (get_buffer(sto, &stv, 1, n * 8, "status") < 0) {
        PyBuffer_Release(&pv); PyBuffer_Release(&cv); PyBuffer_Release(&sv); return NULL;
    }
    if (get_buffer(ro, &rv, 1, n * 8, "res") < 0) {
        PyBuffer_Release(&pv); PyBuffer_Release(&cv); PyBuffer_Release(&sv); PyBuffer_Release(&stv); return NULL;
    }
    if (check_format(&sv, "d", "sols") < 0 || check_format(&stv, "b", "status") < 0 || check_format(&rv, "d", "res") < 0) {
        PyBuffer_Release(&pv); PyBuffer_Release(&cv); PyBuffer_Release(&sv); PyBuffer_Release(&stv); PyBuffer_Release(&rv);
        return NULL;
    }
    const double *refs = NULL;
    if (fo != Py_None) {
        if (get_buffer(fo, &fv, 0, n * 6, "refs") < 0 || check_format(&fv, "d", "refs") < 0) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "refs: expected N*6 float64");
            PyBuffer_Release(&pv); PyBuffer_Release(&cv); PyBuffer_Release(&sv); PyBuffer_Release(&stv);
            PyBuffer_Release(&rv);
            return NULL;
        }
        refs = (const double *)fv.buf;
    }
    const double *c = (const double *)cv.buf;
    double *sols = (double *)sv.buf, *res = (double *)rv.buf;
    signed char *status = (signed char *)stv.buf;
    stats_t st = {0};
    Py_ssize_t handed = 0;
    work_t base = {P, c, refs, sols, res, status, n, NULL, 0, {0}};
    int threads = thread_count(want, n);
    Py_BEGIN_ALLOW_THREADS
    solve_all(&base, threads, &st, &handed);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&pv); PyBuffer_Release(&cv); PyBuffer_Release(&sv); PyBuffer_Release(&stv); PyBuffer_Release(&rv);
    if (refs) PyBuffer_Release(&fv);
    return Py_BuildValue("n(llllllllll)", handed, st.rows, st.fast, st.verdict, st.fallback, st.robust,
                         st.dropped, st.h_special, st.h_singular, st.exact, st.lanes);
}

PyDoc_STRVAR(solve_one_doc,
"solve_one(params, pose, ref=None) -> None or (flat, any_singular, smallest_residual)\n\n"
"One flange pose (a float64 buffer of 8).  None: the numpy path decides.  Else the distinct valid\n"
"branches' joints in branch order as one flat list of 6k floats, whether any has |sin θ5| < 1e-6,\n"
"and the smallest residual (inf if no branch was refined).");

static PyObject *calik_solve_one(PyObject *self, PyObject *args)
{
    PyObject *po, *co, *fo = Py_None;
    if (!PyArg_ParseTuple(args, "OO|O", &po, &co, &fo)) return NULL;
    Py_buffer pv, cv, fv;
    if (get_buffer(po, &pv, 0, -1, "params") < 0) return NULL;
    if (check_format(&pv, "d", "params") < 0 || pv.len / 8 < P_MIN
        || !params_complete((const double *)pv.buf, pv.len / 8)) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "params: too short");
        PyBuffer_Release(&pv);
        return NULL;
    }
    if (get_buffer(co, &cv, 0, 8, "pose") < 0) { PyBuffer_Release(&pv); return NULL; }
    if (check_format(&cv, "d", "pose") < 0) { PyBuffer_Release(&pv); PyBuffer_Release(&cv); return NULL; }
    const double *ref = NULL;
    if (fo != Py_None) {
        if (get_buffer(fo, &fv, 0, 6, "ref") < 0 || check_format(&fv, "d", "ref") < 0) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "ref: expected 6 float64");
            PyBuffer_Release(&pv); PyBuffer_Release(&cv);
            return NULL;
        }
        ref = (const double *)fv.buf;
    }
    double sols[48], res[8];
    signed char status[8];
    stats_t st = {0};
    int handed = solve_pose((const double *)pv.buf, (const double *)cv.buf, ref, sols, status, res, &st);
    PyBuffer_Release(&pv);
    PyBuffer_Release(&cv);
    if (ref) PyBuffer_Release(&fv);
    if (handed) Py_RETURN_NONE;
    /* the distinct valid branches (joints within DISTINCT rad of an earlier one are the same solution) */
    const double DISTINCT = 1e-11;
    int keep[8], k = 0, singular = 0;
    double best = INFINITY;
    for (int b = 0; b < 8; b++) {
        if (res[b] < best) best = res[b];
        if (status[b] != ST_VALID) continue;
        int dup = 0;
        for (int j = 0; j < k && !dup; j++) {
            int same = 1;
            for (int i = 0; i < 6 && same; i++) same = fabs(wrapa(sols[6 * b + i] - sols[6 * keep[j] + i])) <= DISTINCT;
            dup = same;
        }
        if (dup) continue;
        keep[k++] = b;
        if (fabs(sin(sols[6 * b + 4])) < 1e-6) singular = 1;
    }
    /* their joints as the bytes of a (k, 6) float64 array (numpy wraps a bytearray without copying) */
    double packed[48];
    for (int j = 0; j < k; j++) memcpy(packed + 6 * j, sols + 6 * keep[j], 6 * sizeof(double));
    PyObject *flat = PyByteArray_FromStringAndSize((const char *)packed, (Py_ssize_t)(6 * k * sizeof(double)));
    if (!flat) return NULL;
    return Py_BuildValue("(Nid)", flat, singular, best);
}

PyDoc_STRVAR(trace_doc,
"trace(params, pose, starts) -> None or list of (row, joints, error)\n\n"
"calibrated._traced of one flange pose (a float64 buffer of 8) from the n failed-branch joints starts\n"
"(float64, n*6, n <= 8): the polished candidates in numpy's order, each the index of its start row, its\n"
"six wrapped joints and its error size.  None when a polish meets a singular Jacobian.  For the tests.");

static PyObject *calik_trace(PyObject *self, PyObject *args)
{
    PyObject *po, *co, *so;
    if (!PyArg_ParseTuple(args, "OOO", &po, &co, &so)) return NULL;
    Py_buffer pv, cv, sv;
    if (get_buffer(po, &pv, 0, -1, "params") < 0) return NULL;
    if (check_format(&pv, "d", "params") < 0 || !params_complete((const double *)pv.buf, pv.len / 8)) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "params: too short");
        PyBuffer_Release(&pv);
        return NULL;
    }
    if (get_buffer(co, &cv, 0, 8, "pose") < 0) { PyBuffer_Release(&pv); return NULL; }
    if (get_buffer(so, &sv, 0, -1, "starts") < 0) { PyBuffer_Release(&pv); PyBuffer_Release(&cv); return NULL; }
    Py_ssize_t n = sv.len / 48;
    if (check_format(&cv, "d", "pose") < 0 || check_format(&sv, "d", "starts") < 0 || sv.len % 48 || n < 1 || n > 8) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "starts: expected 1 to 8 rows of 6 float64");
        PyBuffer_Release(&pv); PyBuffer_Release(&cv); PyBuffer_Release(&sv);
        return NULL;
    }
    const double *P = (const double *)pv.buf, *c = (const double *)cv.buf;
    double start[8][6], n2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3], inv = 1.0 / sqrt(n2);
    memcpy(start, sv.buf, n * 48);
    double rt[4] = {c[0] * inv, c[1] * inv, c[2] * inv, c[3] * inv};
    double dw = c[4] * inv, dx = c[5] * inv, dy = c[6] * inv, dz = c[7] * inv;
    double tt[3] = {2.0 * (-dw * rt[1] + dx * rt[0] - dy * rt[3] + dz * rt[2]),
                    2.0 * (-dw * rt[2] + dx * rt[3] + dy * rt[0] - dz * rt[1]),
                    2.0 * (-dw * rt[3] - dx * rt[2] + dy * rt[1] + dz * rt[0])};
    int max = 8 * 4 * ((int)P[P_TRACE_STEPS] / 2 + 1), nc, singular = 0;
    cand_t *cand = malloc(sizeof(cand_t) * max);
    double (*cq)[6] = malloc(sizeof(double[6]) * max), *cz = malloc(sizeof(double) * max);
    if (!cand || !cq || !cz) {
        free(cand); free(cq); free(cz);
        PyBuffer_Release(&pv); PyBuffer_Release(&cv); PyBuffer_Release(&sv);
        return PyErr_NoMemory();
    }
    Py_BEGIN_ALLOW_THREADS
    nc = traced(P, rt, tt, (int)n, start, cand, max);
    for (int k = 0; k < nc && !singular; k++)
        singular = polish(P, rt, tt, cand[k].q, cand[k].q, 0, (int)P[P_TRACE_POLISH], cq[k], &cz[k]) < 0;
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&pv); PyBuffer_Release(&cv); PyBuffer_Release(&sv);
    PyObject *out = singular ? Py_None : PyList_New(nc);
    if (singular) Py_INCREF(out);
    for (int k = 0; out && !singular && k < nc; k++) {
        PyObject *item = Py_BuildValue("(i(dddddd)d)", cand[k].row, cq[k][0], cq[k][1], cq[k][2], cq[k][3],
                                       cq[k][4], cq[k][5], cz[k]);
        if (!item) { Py_DECREF(out); out = NULL; break; }
        PyList_SET_ITEM(out, k, item);
    }
    free(cand); free(cq); free(cz);
    return out;
}

static PyMethodDef methods[] = {
    {"solve", calik_solve, METH_VARARGS, solve_doc},
    {"solve_one", calik_solve_one, METH_VARARGS, solve_one_doc},
    {"trace", calik_trace, METH_VARARGS, trace_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_ur3dq_calik",
    "The compiled kernel of ur3dq's calibrated inverse kinematics (see ur3dq.calibrated_kernel).", -1, methods,
};

PyMODINIT_FUNC PyInit__ur3dq_calik(void)
{
#if HAVE_LANES
    lanes_ok = __builtin_cpu_supports("avx2") != 0;
#endif
    PyObject *m = PyModule_Create(&module);
    if (m && (PyModule_AddIntConstant(m, "PARAMS_MIN", P_MIN) < 0 || PyModule_AddIntConstant(m, "ABI", 10) < 0
              || PyModule_AddIntConstant(m, "LANES_AVAILABLE", lanes_ok) < 0)) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
