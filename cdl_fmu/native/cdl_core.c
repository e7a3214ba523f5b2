/*
 * The CDL closed loop's equations in C, the twin of cdl_fmu/core (see cdl_core.h). Each function
 * names the Python function it mirrors and keeps its arithmetic in the same order.
 */
#include "cdl_core.h"

#include <math.h>

#include "ziggurat_widths.h" /* generated at build time from the installed NumPy (ziggurat.py) */

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

static VehicleParams vehicle(const double a[5]) { VehicleParams p = {a[0], a[1], a[2], a[3], a[4]}; return p; }
static FrictionParams friction(const double a[4]) { FrictionParams f = {a[0], a[1], a[2], a[3]}; return f; }
static ObserverParams observer(const double a[5]) { ObserverParams p = {a[0], a[1], a[2], a[3], a[4]}; return p; }
static ControllerParams controller(const double a[7]) {
    ControllerParams c = {a[0], a[1], a[2], a[3], a[4], a[5], a[6]};
    return c;
}
static EllipseParams ellipse(const double a[6]) { EllipseParams e = {a[0], a[1], a[2], a[3], a[4], a[5]}; return e; }

/* ================================================================ unicycle.py */

/* taubar = J^T B tau: (tau_v, tau_omega) = ((tau_R + tau_L)/r, R (tau_R - tau_L)/r)  (`dynamics_v`) */
void cdl_wheel_to_body(double tau_R, double tau_L, const VehicleParams* p, double* tau_v, double* tau_omega) {
    *tau_v = (tau_R + tau_L) / p->r;
    *tau_omega = p->R * (tau_R - tau_L) / p->r;
}

/* tau = (J^T B)^-1 taubar: (tau_R, tau_L) = r/2 (tau_v +- tau_omega / R) */
void cdl_body_to_wheel(double tau_v, double tau_omega, const VehicleParams* p, double* tau_R, double* tau_L) {
    *tau_R = 0.5 * p->r * (tau_v + tau_omega / p->R);
    *tau_L = 0.5 * p->r * (tau_v - tau_omega / p->R);
}

/* H(u) = Cbar(u) u + Fbar(u) (`unknown_dynamics`): Cbar u = (-m d omega^2, m d v omega),
 * Fbar = [c_v1 m v + c_v2 m v^2, c_w1 I omega + c_w2 I omega^2] */
void cdl_H_true(double v, double omega, const VehicleParams* p, const FrictionParams* f, double* Hv, double* Hw) {
    double cv = -p->m * p->d * omega * omega, cw = p->m * p->d * v * omega;
    double fv = f->c_v1 * p->m * v + f->c_v2 * p->m * v * v;
    double fw = f->c_w1 * p->I * omega + f->c_w2 * p->I * omega * omega;
    *Hv = cv + fv;
    *Hw = cw + fw;
}

/* `kinematics` and `dynamics_v`: (x', y', theta') = (v cos theta, v sin theta, omega);
 * Mbar u' = taubar - Cbar(u) u - Fbar(u), Mbar = diag(m, m d^2 + I) */
void cdl_unicycle_field(double theta, double v, double omega, double tau_v, double tau_omega, const VehicleParams* p,
                    const FrictionParams* f, double out[5]) {
    double Hv, Hw;
    cdl_H_true(v, omega, p, f, &Hv, &Hw);
    out[0] = v * cos(theta);
    out[1] = v * sin(theta);
    out[2] = omega;
    out[3] = (tau_v - Hv) / p->m;
    out[4] = (tau_omega - Hw) / (p->m * p->d * p->d + p->I);
}

/* ================================================================ observer.py */

/* an angle wrapped to (-pi, pi] as atan2(sin e, cos e) */
double cdl_wrap(double angle) { return atan2(sin(angle), cos(angle)); }

/* (p_x, p_y) = (x cos th + y sin th, y cos th - x sin th)  (`p_rotatry_frame`) */
void cdl_rotating_frame(double x, double y, double theta, double* p_x, double* p_y) {
    double c = cos(theta), s = sin(theta);
    *p_x = x * c + y * s;
    *p_y = y * c - x * s;
}

/* `observer_omega`, `observer_v`:
 * theta_hat' = omega_hat + (l1/eps) e_th,  omega_hat' = (l2/eps^2) e_th,
 * p_x_hat' = v_hat + p_y omega_hat + (l1/eps) e_p,  v_hat' = (l2/eps^2) e_p,
 * e_th = cdl_wrap(theta - theta_hat), e_p = p_x - p_x_hat */
void cdl_observer_field(double theta_hat, double omega_hat, double p_x_hat, double v_hat, double x, double y,
                    double theta, const ObserverParams* p, double out[4]) {
    double px, py;
    cdl_rotating_frame(x, y, theta, &px, &py);
    double e_th = cdl_wrap(theta - theta_hat);
    double e_p = px - p_x_hat;
    double k1 = p->l1 / p->eps;
    double k2 = p->l2 / (p->eps * p->eps);
    out[0] = omega_hat + k1 * e_th;
    out[1] = k2 * e_th;
    out[2] = v_hat + py * omega_hat + k1 * e_p;
    out[3] = k2 * e_p;
}

/* theta_hat = theta, p_x_hat = p_x, v_hat = omega_hat = 0 (no peaking); x_hat = [theta_hat, omega_hat, p_x_hat, v_hat] */
void cdl_observer_init(double x, double y, double theta, double x_hat[4]) {
    double px, py;
    cdl_rotating_frame(x, y, theta, &px, &py);
    x_hat[0] = theta;
    x_hat[1] = 0.0;
    x_hat[2] = px;
    x_hat[3] = 0.0;
}

/* clip(value, -bound, bound); a NaN stays NaN, as with NumPy */
double cdl_saturate(double value, double bound) {
    double v = value < -bound ? -bound : value;
    return v > bound ? bound : v;
}

/* |R(h lambda)| <= 1 for both eigenvalues of [[-l1/eps, 1], [-l2/eps^2, 0]], R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 */
static int rk4_stable(double h, const ObserverParams* p) {
    double disc = p->l1 * p->l1 - 4.0 * p->l2;
    double re[2], im[2];
    if (disc >= 0.0) {
        double s = sqrt(disc);
        re[0] = (-p->l1 + s) / (2.0 * p->eps); re[1] = (-p->l1 - s) / (2.0 * p->eps);
        im[0] = im[1] = 0.0;
    } else {
        double s = sqrt(-disc);
        re[0] = re[1] = -p->l1 / (2.0 * p->eps);
        im[0] = s / (2.0 * p->eps); im[1] = -im[0];
    }
    for (int k = 0; k < 2; k++) {
        double zr = h * re[k], zi = h * im[k];
        double z2r = zr * zr - zi * zi, z2i = 2.0 * zr * zi;
        double z3r = z2r * zr - z2i * zi, z3i = z2r * zi + z2i * zr;
        double z4r = z2r * z2r - z2i * z2i, z4i = 2.0 * z2r * z2i;
        double Rr = 1.0 + zr + z2r / 2.0 + z3r / 6.0 + z4r / 24.0;
        double Ri = zi + z2i / 2.0 + z3i / 6.0 + z4i / 24.0;
        if (!(hypot(Rr, Ri) <= 1.0)) return 0;
    }
    return 1;
}

/* The largest step for which classical RK4 is stable on the observer's error dynamics (bisection),
 * about 2.6 eps for l1 = l2 = 1 (observer.rk4_stable_step) */
double cdl_rk4_stable_step(const ObserverParams* p) {
    double lo = 0.0, hi = 10.0 * p->eps;
    while (rk4_stable(hi, p)) { lo = hi; hi = 2.0 * hi; }
    for (int i = 0; i < 60; i++) {
        double mid = 0.5 * (lo + hi);
        if (rk4_stable(mid, p)) lo = mid; else hi = mid;
    }
    return lo;
}

/* ================================================================ reference.py */

/* continuous heading of the tangent (-a w sin s, b w cos s) (reference._heading) */
static double heading(double s, double a, double b, double w) {
    double sn = sin(s), cs = cos(s);
    double delta = atan2((a - b) * sn * cs, a * sn * sn + b * cs * cs);
    return s + copysign(M_PI / 2, w) + delta;
}

/* The seven reference signals (x_r, y_r, theta_r, v_r, omega_r, v_r_dot, omega_r_dot) at t
 * (reference.ellipse_signals_arrays): s = w t + phase, D(s) = a^2 sin^2 s + b^2 cos^2 s,
 * v_r = |w| sqrt(D), omega_r = a b w / D, v_r_dot = |w| w (a^2 - b^2) sin s cos s / sqrt(D),
 * omega_r_dot = -2 a b w^2 (a^2 - b^2) sin s cos s / D^2 */
void cdl_ellipse_signals(double t, const EllipseParams* e, double out[7]) {
    double a = e->a_x, b = e->a_y, w = e->rate;
    double s = w * t + e->phase;
    double sn = sin(s), cs = cos(s);
    double D = a * a * sn * sn + b * b * cs * cs;
    double k = (a * a - b * b) * sn * cs;
    double th0 = heading(e->phase, a, b, w);
    double offset = 2.0 * M_PI * floor((th0 - atan2(sin(th0), cos(th0))) / (2.0 * M_PI) + 0.5);
    double sqrtD = sqrt(D);
    out[0] = e->c_x + a * cs;
    out[1] = e->c_y + b * sn;
    out[2] = heading(s, a, b, w) - offset;
    out[3] = fabs(w) * sqrtD;
    out[4] = a * b * w / D;
    out[5] = fabs(w) * w * k / sqrtD;
    out[6] = -2.0 * a * b * w * w * k / (D * D);
}

/* ================================================================ control.py, rbf.py */

/* [x_e, y_e, th_e] = [[cos th, sin th, 0], [-sin th, cos th, 0], [0, 0, 1]] (q_r - q), th_e wrapped */
void cdl_body_frame_error(double x, double y, double th, double x_r, double y_r, double theta_r, double* x_e, double* y_e,
                      double* th_e) {
    double dx = x_r - x, dy = y_r - y;
    double c = cos(th), s = sin(th);
    *x_e = c * dx + s * dy;
    *y_e = -s * dx + c * dy;
    *th_e = cdl_wrap(theta_r - th);
}

/* `uc`: v_c = v_r cos th_e + Kx x_e; omega_c = omega_r + v_r Ky y_e + Kth sin th_e */
void cdl_uc(double x_e, double y_e, double th_e, double v_r, double omega_r, const ControllerParams* c, double* v_c,
        double* w_c) {
    *v_c = v_r * cos(th_e) + c->Kx * x_e;
    *w_c = omega_r + v_r * c->Ky * y_e + c->Kth * sin(th_e);
}

/* d/dt `uc` along the error dynamics (`error_dynamics_q`), with (v, omega) = the estimates */
void cdl_uc_dot(double x_e, double y_e, double th_e, double v_r, double omega_r, double v_r_dot, double omega_r_dot,
            double v, double omega, const ControllerParams* c, double* vc_dot, double* wc_dot) {
    double cs = cos(th_e), sn = sin(th_e);
    double xe_dot = v_r * cs + omega * y_e - v;
    double ye_dot = v_r * sn - omega * x_e;
    double th_dot = omega_r - omega;
    *vc_dot = v_r_dot * cs - v_r * sn * th_dot + c->Kx * xe_dot;
    *wc_dot = omega_r_dot + c->Ky * (v_r_dot * y_e + v_r * ye_dot) + c->Kth * cs * th_dot;
}

/* `input_actual`: taubar = Mbar u_c' + W^T S(X) + Ku (u_c - u_hat) + [x_e, sin(th_e) / Ky] */
void cdl_torque_law(double vc_dot, double wc_dot, double nn_v, double nn_w, double v_c, double w_c, double v_hat,
                double omega_hat, double x_e, double th_e, const VehicleParams* p, const ControllerParams* c,
                double* tau_v, double* tau_w) {
    *tau_v = p->m * vc_dot + nn_v + c->Ku * (v_c - v_hat) + x_e;
    *tau_w = (p->m * p->d * p->d + p->I) * wc_dot + nn_w + c->Ku * (w_c - omega_hat) + sin(th_e) / c->Ky;
}

/* s_i = exp(-((v - mu_i,v)^2 + (omega - mu_i,omega)^2) / sigma^2) */
void cdl_gaussian(double v, double omega, const double* mu_v, const double* mu_w, size_t n, double sigma, double* S) {
    for (size_t i = 0; i < n; i++) {
        double dv = v - mu_v[i];
        double dw = omega - mu_w[i];
        S[i] = exp(-(dv * dv + dw * dw) / (sigma * sigma));
    }
}

/* np.linspace(lo, hi, n): lo + k (hi - lo)/(n - 1), the last exactly hi */
static double linspace_at(double lo, double hi, int n, int k) {
    if (n == 1) return lo;
    if (k == n - 1) return hi;
    double step = (hi - lo) / (double)(n - 1);
    return (double)k * step + lo;
}

/* lattice centres, the omega index fastest: i = i_v n_omega + i_omega (rbf.centres) */
void cdl_centres(int n_v, int n_omega, double v_min, double v_max, double omega_min, double omega_max, double* mu_v,
             double* mu_w) {
    for (int iv = 0; iv < n_v; iv++)
        for (int iw = 0; iw < n_omega; iw++) {
            mu_v[iv * n_omega + iw] = linspace_at(v_min, v_max, n_v, iv);
            mu_w[iv * n_omega + iw] = linspace_at(omega_min, omega_max, n_omega, iw);
        }
}

/* W^T S(X), W (n, 2) row-major */
void cdl_nn_output(const double* W, const double* S, size_t n, double nn[2]) {
    double a = 0.0, b = 0.0;
    for (size_t i = 0; i < n; i++) {
        a += W[2 * i] * S[i];
        b += W[2 * i + 1] * S[i];
    }
    nn[0] = a;
    nn[1] = b;
}

/* ================================================================ integrators.py, learning.py, metrics.py */

/* RK4 of x' = c - a x with c, a held, in closed form: x + h (c - a x) (1 - z/2 + z^2/6 - z^3/24), z = a h */
double cdl_rk4_step_linear(double x, double c, double a, double h) {
    double z = a * h;
    return x + h * (c - a * x) * (1.0 - z / 2.0 + z * z / 6.0 - z * z * z / 24.0);
}

/* the part of the segment (t0, W0)-(t1, W1) inside [t_a, t_b] added to integral (trapezoidal rule, linear
 * interpolation at a window end); returns the time covered (`W_bar`) */
double cdl_window_segment(double* integral, size_t count, double t_a, double t_b, double t0, const double* W0, double t1,
                      const double* W1) {
    double lo = t0 >= t_a ? t0 : t_a, hi = t1 <= t_b ? t1 : t_b;
    if (hi <= lo || t1 <= t0) return 0.0;
    double a = (lo - t0) / (t1 - t0), b = (hi - t0) / (t1 - t0);
    for (size_t i = 0; i < count; i++) {
        double Wlo = W0[i] + a * (W1[i] - W0[i]);
        double Whi = W0[i] + b * (W1[i] - W0[i]);
        integral[i] += 0.5 * (hi - lo) * (Wlo + Whi);
    }
    return hi - lo;
}

/* the 1-norms of W's two columns, W (n, 2) row-major */
void cdl_weight_norm1(const double* W, size_t n, double norms[2]) {
    double a = 0.0, b = 0.0;
    for (size_t i = 0; i < n; i++) {
        a += fabs(W[2 * i]);
        b += fabs(W[2 * i + 1]);
    }
    norms[0] = a;
    norms[1] = b;
}

/* ================================================================ sensor.py: NumPy's random numbers */

/* SeedSequence's hash (numpy.random.bit_generator), on 32-bit words */
#define SS_INIT_A 0x43b0d7e5u
#define SS_MULT_A 0x931e8875u
#define SS_INIT_B 0x8b51f9ddu
#define SS_MULT_B 0x58f38dedu
#define SS_MIX_L 0xca01f9ddu
#define SS_MIX_R 0x4973f715u

static uint32_t ss_hashmix(uint32_t value, uint32_t* hash_const) {
    value ^= *hash_const;
    *hash_const *= SS_MULT_A;
    value *= *hash_const;
    value ^= value >> 16;
    return value;
}

static uint32_t ss_mix(uint32_t x, uint32_t y) {
    uint32_t r = SS_MIX_L * x - SS_MIX_R * y;
    r ^= r >> 16;
    return r;
}

/* the high 64 bits of a 64 x 64-bit product, in portable C */
static uint64_t mulhi64(uint64_t a, uint64_t b) {
    uint64_t a0 = a & 0xffffffffu, a1 = a >> 32, b0 = b & 0xffffffffu, b1 = b >> 32;
    uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint64_t mid = (p00 >> 32) + (p01 & 0xffffffffu) + (p10 & 0xffffffffu);
    return p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32);
}

/* state = state * M + inc (mod 2^128), M = PCG's default 128-bit multiplier */
static void pcg64_step(Pcg64* g) {
    const uint64_t m_hi = 2549297995355413924ULL, m_lo = 4865540595714422341ULL;
    uint64_t lo = g->state_lo * m_lo;
    uint64_t hi = mulhi64(g->state_lo, m_lo) + g->state_hi * m_lo + g->state_lo * m_hi;
    uint64_t lo2 = lo + g->inc_lo;
    hi += g->inc_hi + (lo2 < lo);
    g->state_hi = hi;
    g->state_lo = lo2;
}

/* PCG64(SeedSequence(seed, spawn_key=(stream,))): the pool of 4 words from the entropy [seed, 0, 0, 0, stream]
 * (the run entropy padded to the pool size before the spawn key), 4 64-bit words from it, then PCG's seeding with
 * state = words 0-1 and sequence = words 2-3 */
void cdl_pcg64_seed_sequence(uint32_t seed, uint32_t stream, Pcg64* g) {
    uint32_t entropy[5] = {seed, 0, 0, 0, stream}, pool[4], hc = SS_INIT_A;
    for (int i = 0; i < 4; i++) pool[i] = ss_hashmix(entropy[i], &hc);
    for (int src = 0; src < 4; src++)
        for (int dst = 0; dst < 4; dst++)
            if (src != dst) pool[dst] = ss_mix(pool[dst], ss_hashmix(pool[src], &hc));
    for (int dst = 0; dst < 4; dst++) pool[dst] = ss_mix(pool[dst], ss_hashmix(entropy[4], &hc));
    uint32_t hb = SS_INIT_B, w[8];
    for (int i = 0; i < 8; i++) {
        uint32_t v = pool[i % 4];
        v ^= hb;
        hb *= SS_MULT_B;
        v *= hb;
        v ^= v >> 16;
        w[i] = v;
    }
    uint64_t val[4];
    for (int k = 0; k < 4; k++) val[k] = (uint64_t)w[2 * k] | ((uint64_t)w[2 * k + 1] << 32);
    g->state_hi = 0;
    g->state_lo = 0;
    g->inc_hi = (val[2] << 1) | (val[3] >> 63);
    g->inc_lo = (val[3] << 1) | 1u;
    pcg64_step(g);
    uint64_t lo = g->state_lo + val[1];
    g->state_hi += val[0] + (lo < g->state_lo);
    g->state_lo = lo;
    pcg64_step(g);
}

/* the next 64 bits: XSL-RR of the advanced state */
uint64_t cdl_pcg64_next(Pcg64* g) {
    pcg64_step(g);
    uint64_t x = g->state_hi ^ g->state_lo;
    unsigned rot = (unsigned)(g->state_hi >> 58);
    return (x >> rot) | (x << ((64u - rot) & 63u));
}

static double next_double(Pcg64* g) { return (double)(cdl_pcg64_next(g) >> 11) * (1.0 / 9007199254740992.0); }

#define ZIGGURAT_R 3.6541528853610087963519472518
#define ZIGGURAT_INV_R 0.27366123732975827203338247596

/* k_0 = r / (w_0 2^52) 2^52, k_1 = 0, k_{i+1} = x_i / x_{i+1} 2^52 and f_i = exp(-x_i^2 / 2), x_i = w_i 2^52
 * (f_0 = 1): what NumPy's tables hold, from its widths */
void cdl_ziggurat_init(Ziggurat* z) {
    const double m1 = 4503599627370496.0; /* 2^52 */
    for (int i = 0; i < 256; i++) z->wi[i] = ZIGGURAT_W[i];
    z->ki[0] = (uint64_t)((ZIGGURAT_R / (z->wi[0] * m1)) * m1);
    z->ki[1] = 0;
    for (int i = 1; i < 255; i++) z->ki[i + 1] = (uint64_t)(((z->wi[i] * m1) / (z->wi[i + 1] * m1)) * m1);
    z->fi[0] = 1.0;
    for (int i = 1; i < 256; i++) {
        double x = z->wi[i] * m1;
        z->fi[i] = exp(-0.5 * x * x);
    }
}

/* Generator.standard_normal (numpy/random/src/distributions: random_standard_normal), word for word */
double cdl_standard_normal(Pcg64* g, const Ziggurat* z) {
    for (;;) {
        uint64_t r = cdl_pcg64_next(g);
        int idx = (int)(r & 0xff);
        r >>= 8;
        int sign = (int)(r & 0x1);
        uint64_t rabs = (r >> 1) & 0x000fffffffffffffULL;
        double x = (double)rabs * z->wi[idx];
        if (sign & 0x1) x = -x;
        if (rabs < z->ki[idx]) return x;
        if (idx == 0) {
            for (;;) {
                double xx = -ZIGGURAT_INV_R * log1p(-next_double(g));
                double yy = -log1p(-next_double(g));
                if (yy + yy > xx * xx) return ((rabs >> 8) & 0x1) ? -(ZIGGURAT_R + xx) : ZIGGURAT_R + xx;
            }
        } else if (((z->fi[idx - 1] - z->fi[idx]) * next_double(g) + z->fi[idx]) < exp(-0.5 * x * x)) {
            return x;
        }
    }
}

void cdl_standard_normal_fill(Pcg64* g, const Ziggurat* z, size_t n, double* out) {
    for (size_t i = 0; i < n; i++) out[i] = cdl_standard_normal(g, z);
}

/* ================================================================ kernels.py */

void cdl_plant_outputs(const double s[5], const double vp[5], const double fp[4], double out[7]) {
    VehicleParams p = vehicle(vp);
    FrictionParams f = friction(fp);
    double Hv, Hw;
    cdl_H_true(s[3], s[4], &p, &f, &Hv, &Hw);
    for (int i = 0; i < 5; i++) out[i] = s[i];
    out[5] = Hv;
    out[6] = Hw;
}

/* RK4 of `kinematics` and `dynamics_v` over h with the wheel torques held; s in place, then the outputs */
void cdl_plant_step(double s[5], const double tau[2], double out[7], const double vp[5], const double fp[4], double h) {
    VehicleParams p = vehicle(vp);
    FrictionParams f = friction(fp);
    double tau_v, tau_w, k1[5], k2[5], k3[5], k4[5], x[5];
    cdl_wheel_to_body(tau[0], tau[1], &p, &tau_v, &tau_w);
    cdl_unicycle_field(s[2], s[3], s[4], tau_v, tau_w, &p, &f, k1);
    for (int i = 0; i < 5; i++) x[i] = s[i] + 0.5 * h * k1[i];
    cdl_unicycle_field(x[2], x[3], x[4], tau_v, tau_w, &p, &f, k2);
    for (int i = 0; i < 5; i++) x[i] = s[i] + 0.5 * h * k2[i];
    cdl_unicycle_field(x[2], x[3], x[4], tau_v, tau_w, &p, &f, k3);
    for (int i = 0; i < 5; i++) x[i] = s[i] + h * k3[i];
    cdl_unicycle_field(x[2], x[3], x[4], tau_v, tau_w, &p, &f, k4);
    for (int i = 0; i < 5; i++) s[i] = s[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    cdl_plant_outputs(s, vp, fp, out);
}

/* (sat v_hat, sat omega_hat, theta_hat, p_x_hat) of x_hat = [theta_hat, omega_hat, p_x_hat, v_hat] */
void cdl_observer_outputs(const double x_hat[4], const double op[5], double out[4]) {
    ObserverParams p = observer(op);
    out[0] = cdl_saturate(x_hat[3], p.v_max);
    out[1] = cdl_saturate(x_hat[1], p.omega_max);
    out[2] = x_hat[0];
    out[3] = x_hat[2];
}

/* RK4 of `observer_omega`, `observer_v` over h with the measured pose held; x_hat in place */
void cdl_observer_step(double x_hat[4], const double pose[3], double out[4], const double op[5], double h) {
    ObserverParams p = observer(op);
    double k1[4], k2[4], k3[4], k4[4], x[4];
    cdl_observer_field(x_hat[0], x_hat[1], x_hat[2], x_hat[3], pose[0], pose[1], pose[2], &p, k1);
    for (int i = 0; i < 4; i++) x[i] = x_hat[i] + 0.5 * h * k1[i];
    cdl_observer_field(x[0], x[1], x[2], x[3], pose[0], pose[1], pose[2], &p, k2);
    for (int i = 0; i < 4; i++) x[i] = x_hat[i] + 0.5 * h * k2[i];
    cdl_observer_field(x[0], x[1], x[2], x[3], pose[0], pose[1], pose[2], &p, k3);
    for (int i = 0; i < 4; i++) x[i] = x_hat[i] + h * k3[i];
    cdl_observer_field(x[0], x[1], x[2], x[3], pose[0], pose[1], pose[2], &p, k4);
    for (int i = 0; i < 4; i++) x_hat[i] = x_hat[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    cdl_observer_outputs(x_hat, op, out);
}

void cdl_reference_outputs(double t, const double ep[6], double out[7]) {
    EllipseParams e = ellipse(ep);
    cdl_ellipse_signals(t, &e, out);
}

/* `input_actual` (with W = W_bar: `input_exp`) of one vehicle: out = (tau_R, tau_L, x_e, y_e, th_e, nn_v,
 * nn_omega); keeps S(X), X = u_hat, and u_tilde = u_c - u_hat for the weight law */
void cdl_controller_outputs(const double pose[3], const double est[2], const double ref[7], const double* W,
                        const double* mu_v, const double* mu_w, size_t n, double sigma, const double vp[5],
                        const double cp[7], double* S, double u_tilde[2], double out[7]) {
    VehicleParams p = vehicle(vp);
    ControllerParams c = controller(cp);
    double v_hat = est[0], omega_hat = est[1];
    double x_e, y_e, th_e, v_c, w_c, vc_dot, wc_dot, nn[2], tau_v, tau_w, tau_R, tau_L;
    cdl_body_frame_error(pose[0], pose[1], pose[2], ref[0], ref[1], ref[2], &x_e, &y_e, &th_e);
    cdl_uc(x_e, y_e, th_e, ref[3], ref[4], &c, &v_c, &w_c);
    cdl_uc_dot(x_e, y_e, th_e, ref[3], ref[4], ref[5], ref[6], v_hat, omega_hat, &c, &vc_dot, &wc_dot);
    cdl_gaussian(v_hat, omega_hat, mu_v, mu_w, n, sigma, S);
    u_tilde[0] = v_c - v_hat;
    u_tilde[1] = w_c - omega_hat;
    cdl_nn_output(W, S, n, nn);
    cdl_torque_law(vc_dot, wc_dot, nn[0], nn[1], v_c, w_c, v_hat, omega_hat, x_e, th_e, &p, &c, &tau_v, &tau_w);
    cdl_body_to_wheel(tau_v, tau_w, &p, &tau_R, &tau_L);
    out[0] = tau_R;
    out[1] = tau_L;
    out[2] = x_e;
    out[3] = y_e;
    out[4] = th_e;
    out[5] = nn[0];
    out[6] = nn[1];
}

/* One step of `weight_updating_law` (RK4, closed form) with S, u_tilde and the neighbour sum held:
 * W' = c - a W, c = Gamma S u_tilde^T + beta sum_j a_ij W_j, a = gamma + beta degree; W (n, 2) in place.
 * Adds the step to the W_bar window integral and returns the time it covered; norms = W's column 1-norms;
 * work: 2 n doubles of scratch */
double cdl_controller_learn(double* W, const double* S, const double u_tilde[2], const double* nsum, size_t n,
                        double degree, const double cp[7], double t, double h, double* integral, double t_a,
                        double t_b, double norms[2], double* work) {
    ControllerParams c = controller(cp);
    double a = c.gamma + c.beta * degree;
    for (size_t i = 0; i < n; i++)
        for (size_t j = 0; j < 2; j++) {
            double ci = c.Gamma * S[i] * u_tilde[j] + c.beta * nsum[2 * i + j];
            work[2 * i + j] = cdl_rk4_step_linear(W[2 * i + j], ci, a, h);
        }
    double covered = cdl_window_segment(integral, 2 * n, t_a, t_b, t, W, t + h, work);
    for (size_t i = 0; i < 2 * n; i++) W[i] = work[i];
    cdl_weight_norm1(W, n, norms);
    return covered;
}
