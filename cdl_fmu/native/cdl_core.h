/*
 * The CDL closed loop's equations in C: the twin of the Python core (cdl_fmu/core), function by
 * function, with the paper's symbols and equation labels. The Python core is the readable reference;
 * tests hold every kernel here to it on random inputs (tests/native/test_c_equations.py).
 *
 * Parameter groups arrive as arrays of their fields in the order of the core's dataclasses
 * (cdl_fmu.core.params.as_array), as the compiled Python kernels take them:
 *   vehicle  (m, I, d, R, r)          friction (c_v1, c_v2, c_w1, c_w2)
 *   observer (eps, l1, l2, v_max, omega_max)
 *   controller (Kx, Ky, Kth, Ku, Gamma, gamma, beta)
 *   ellipse  (c_x, c_y, a_x, a_y, phase, rate)
 *
 * Compiled with -ffp-contract=off and without -ffast-math: results then differ from the Python
 * core only where the math libraries do (exp, sin, cos, atan2, sqrt is exact).
 */
#ifndef CDL_CORE_H
#define CDL_CORE_H

#include <stddef.h>
#include <stdint.h>

#if defined(CDL_CORE_EXPORT) && defined(_WIN32)
#define CDL_API __declspec(dllexport)
#elif defined(CDL_CORE_EXPORT)
#define CDL_API __attribute__((visibility("default")))
#else
#define CDL_API
#endif

typedef struct { double m, I, d, R, r; } VehicleParams;
typedef struct { double c_v1, c_v2, c_w1, c_w2; } FrictionParams;
typedef struct { double eps, l1, l2, v_max, omega_max; } ObserverParams;
typedef struct { double Kx, Ky, Kth, Ku, Gamma, gamma, beta; } ControllerParams;
typedef struct { double c_x, c_y, a_x, a_y, phase, rate; } EllipseParams;

/* ---------------------------------------------------------------- unicycle (kinematics, dynamics_v) */
CDL_API void cdl_wheel_to_body(double tau_R, double tau_L, const VehicleParams* p, double* tau_v, double* tau_omega);
CDL_API void cdl_body_to_wheel(double tau_v, double tau_omega, const VehicleParams* p, double* tau_R, double* tau_L);
CDL_API void cdl_H_true(double v, double omega, const VehicleParams* p, const FrictionParams* f, double* Hv, double* Hw);
CDL_API void cdl_unicycle_field(double theta, double v, double omega, double tau_v, double tau_omega,
                            const VehicleParams* p, const FrictionParams* f, double out[5]);

/* ---------------------------------------------------------------- observer (observer_omega, observer_v) */
CDL_API double cdl_wrap(double angle);
CDL_API void cdl_rotating_frame(double x, double y, double theta, double* p_x, double* p_y);
CDL_API void cdl_observer_field(double theta_hat, double omega_hat, double p_x_hat, double v_hat, double x, double y,
                            double theta, const ObserverParams* p, double out[4]);
CDL_API void cdl_observer_init(double x, double y, double theta, double x_hat[4]);
CDL_API double cdl_saturate(double value, double bound);
CDL_API double cdl_rk4_stable_step(const ObserverParams* p);

/* ---------------------------------------------------------------- reference (section 5) */
CDL_API void cdl_ellipse_signals(double t, const EllipseParams* e, double out[7]);

/* ---------------------------------------------------------------- controller (uc, input_actual, input_exp) */
CDL_API void cdl_body_frame_error(double x, double y, double th, double x_r, double y_r, double theta_r, double* x_e,
                              double* y_e, double* th_e);
CDL_API void cdl_uc(double x_e, double y_e, double th_e, double v_r, double omega_r, const ControllerParams* c,
                double* v_c, double* w_c);
CDL_API void cdl_uc_dot(double x_e, double y_e, double th_e, double v_r, double omega_r, double v_r_dot,
                    double omega_r_dot, double v, double omega, const ControllerParams* c, double* vc_dot,
                    double* wc_dot);
CDL_API void cdl_torque_law(double vc_dot, double wc_dot, double nn_v, double nn_w, double v_c, double w_c, double v_hat,
                        double omega_hat, double x_e, double th_e, const VehicleParams* p, const ControllerParams* c,
                        double* tau_v, double* tau_w);
/* RBF network (section 2.2): s_i = exp(-||X - mu_i||^2 / sigma^2) */
CDL_API void cdl_gaussian(double v, double omega, const double* mu_v, const double* mu_w, size_t n, double sigma,
                      double* S);
CDL_API void cdl_centres(int n_v, int n_omega, double v_min, double v_max, double omega_min, double omega_max,
                     double* mu_v, double* mu_w);
CDL_API void cdl_nn_output(const double* W, const double* S, size_t n, double nn[2]);

/* ---------------------------------------------------------------- learning (weight_updating_law, W_bar) */
CDL_API double cdl_rk4_step_linear(double x, double c, double a, double h);
CDL_API double cdl_window_segment(double* integral, size_t count, double t_a, double t_b, double t0, const double* W0,
                              double t1, const double* W1);
CDL_API void cdl_weight_norm1(const double* W, size_t n, double norms[2]);

/* ---------------------------------------------------------------- random numbers (sensor.py) */
/* NumPy's PCG64 (XSL-RR 128/64): a 128-bit state and increment, as hi/lo words */
typedef struct { uint64_t state_hi, state_lo, inc_hi, inc_lo; } Pcg64;
/* NumPy's standard-normal ziggurat: the strip widths (from NumPy, ziggurat.py) and what follows from them */
typedef struct { uint64_t ki[256]; double wi[256], fi[256]; } Ziggurat;
/* PCG64(SeedSequence(seed, spawn_key=(stream,))): each vehicle its own stream */
CDL_API void cdl_pcg64_seed_sequence(uint32_t seed, uint32_t stream, Pcg64* g);
CDL_API uint64_t cdl_pcg64_next(Pcg64* g);
CDL_API void cdl_ziggurat_init(Ziggurat* z);
/* Generator.standard_normal(): the same draws, from the same words */
CDL_API double cdl_standard_normal(Pcg64* g, const Ziggurat* z);
CDL_API void cdl_standard_normal_fill(Pcg64* g, const Ziggurat* z, size_t n, double* out);

/* ---------------------------------------------------------------- the slaves' kernels (kernels.py) */
CDL_API void cdl_plant_outputs(const double s[5], const double vp[5], const double fp[4], double out[7]);
CDL_API void cdl_plant_step(double s[5], const double tau[2], double out[7], const double vp[5], const double fp[4],
                        double h);
CDL_API void cdl_observer_outputs(const double x_hat[4], const double op[5], double out[4]);
CDL_API void cdl_observer_step(double x_hat[4], const double pose[3], double out[4], const double op[5], double h);
CDL_API void cdl_reference_outputs(double t, const double ep[6], double out[7]);
CDL_API void cdl_controller_outputs(const double pose[3], const double est[2], const double ref[7], const double* W,
                                const double* mu_v, const double* mu_w, size_t n, double sigma, const double vp[5],
                                const double cp[7], double* S, double u_tilde[2], double out[7]);
CDL_API double cdl_controller_learn(double* W, const double* S, const double u_tilde[2], const double* nsum, size_t n,
                                double degree, const double cp[7], double t, double h, double* integral, double t_a,
                                double t_b, double norms[2], double* work);

#endif
