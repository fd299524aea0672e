/* rubblebridge LAMMPS plugin: the published material model (MODEL.md section 7), SI units.
 *
 * Mie-Grueneisen EOS with Hugoniot reference (both branches, energy term) or linear EOS;
 * Collins et al. (2004) intact (Lundborg) / damaged (Coulomb) strength; Ivanov damage;
 * von Mises radial return. Every function mirrors rubblebridge.physics (eos.py, strength.py,
 * damage.py) operation by operation, so that this engine and the reference solver agree to
 * round-off. Symmetric tensors are stored as 6 values: xx yy zz xy xz yz.
 */
#ifndef RUBBLE_MATERIAL_H
#define RUBBLE_MATERIAL_H

#include <cmath>
#include <cstdint>
#include <limits>

namespace RubbleBridge {

enum Eos { EOS_MIE_GRUNEISEN = 0, EOS_LINEAR = 1 };
enum Strength { STR_COLLINS = 0, STR_ELASTIC = 1, STR_LINEAR_PLASTIC = 2, STR_HYDRO = 3 };
//! tensile failure of Collins material (rubblebridge.physics.fracture)
enum Tensile { TEN_NONE = 0, TEN_PMIN = 1, TEN_PRINCIPAL = 2, TEN_GRADY_KIPP = 3 };

//! sound-speed floor as a fraction of C1 (rubblebridge.physics.eos.C_FLOOR)
constexpr double C_FLOOR = 0.1;

struct Material {
  double rho0 = 3214.0, gamma = 1.0, C1 = 6220.0, S1 = 0.83, G = 74.6e9;
  double Y_i0 = 90e6, mu_i = 0.8, Y_M = 1500e6, Y_d0 = 1.0e6, mu_d = 0.6, Y_d_lim = 2500e6;
  double eps_fc = 1e-4, B = 1e-11, p_c = 300e6, eps_ero = 0.9, yield_stress = 90e6;
  double tensile_strength = 10e6, weibull_k = 4e35, weibull_m = 9.0, crack_speed = 0.4, flaw_seed = 1.0;
  int eos = EOS_MIE_GRUNEISEN;
  int strength = STR_COLLINS;
  int tensile = TEN_NONE;
  bool has_strength() const { return strength != STR_HYDRO; }
  bool plastic() const { return strength == STR_COLLINS || strength == STR_LINEAR_PLASTIC; }
};

inline double hugoniot_pressure(double mu, const Material &m)
{
  const double k = m.rho0 * m.C1 * m.C1;
  const double d = 1.0 - (m.S1 - 1.0) * (mu > 0.0 ? mu : 0.0);
  return mu >= 0.0 ? k * mu * (1.0 + mu) / (d * d) : k * mu;
}

inline double hugoniot_pressure_dmu(double mu, const Material &m)
{
  const double k = m.rho0 * m.C1 * m.C1;
  const double mm = mu > 0.0 ? mu : 0.0;
  const double d = 1.0 - (m.S1 - 1.0) * mm;
  const double comp = k * ((1.0 + 2.0 * mm) / (d * d) + 2.0 * (m.S1 - 1.0) * mm * (1.0 + mm) / (d * d * d));
  return mu >= 0.0 ? comp : k;
}

inline double hugoniot_energy(double mu, const Material &m)
{
  return 0.5 * hugoniot_pressure(mu, m) / m.rho0 * mu / (1.0 + mu);
}

//! EOS pressure (Pa) without the damage clamp
inline double eos_pressure(double rho, double e, const Material &m)
{
  const double mu = rho / m.rho0 - 1.0;
  if (m.eos == EOS_LINEAR) return m.rho0 * m.C1 * m.C1 * mu;
  return hugoniot_pressure(mu, m) + m.gamma * rho * (e - hugoniot_energy(mu, m));
}

//! pressure used by the solver: fully damaged Collins material carries no tension; with
//! grady-kipp tension is carried as (1 - D) p (rubblebridge.physics.fracture.tension_factor)
inline double pressure(double rho, double e, double D, const Material &m)
{
  double p = eos_pressure(rho, e, m);
  if (m.strength != STR_COLLINS || p >= 0.0) return p;
  if (D >= 1.0) return 0.0;
  if (m.tensile == TEN_GRADY_KIPP) return (1.0 - D) * p;
  return p;
}

//! bulk sound speed (m/s), floored at C_FLOOR C1
inline double bulk_sound_speed(double rho, double e, const Material &m)
{
  double c2;
  if (m.eos == EOS_LINEAR) {
    c2 = m.rho0 * m.C1 * m.C1 / m.rho0;
  } else {
    const double mu = rho / m.rho0 - 1.0;
    const double eh = hugoniot_energy(mu, m);
    const double ph = hugoniot_pressure(mu, m);
    const double p = ph + m.gamma * rho * (e - eh);
    const double dph = hugoniot_pressure_dmu(mu, m);
    const double deh = 0.5 / m.rho0 * (dph * mu / (1.0 + mu) + ph / ((1.0 + mu) * (1.0 + mu)));
    const double dp_drho = dph / m.rho0 + m.gamma * (e - eh) - m.gamma * rho * deh / m.rho0;
    const double dp_de = m.gamma * rho;
    c2 = dp_drho + p / (rho * rho) * dp_de;
  }
  const double fl = C_FLOOR * m.C1;
  return std::sqrt(c2 > fl * fl ? c2 : fl * fl);
}

//! longitudinal sound speed sqrt(c^2 + 4 G / (3 rho)) (bulk c for hydro), m/s
inline double longitudinal_sound_speed(double rho, double e, const Material &m)
{
  const double c = bulk_sound_speed(rho, e, m);
  if (m.strength == STR_HYDRO) return c;
  return std::sqrt(c * c + 4.0 * m.G / (3.0 * rho));
}

inline double lundborg_intact(double p, const Material &m)
{
  if (m.mu_i == 0.0) return m.Y_i0;
  const double dy = m.Y_M - m.Y_i0;
  const double p_zero = -m.Y_i0 * dy / (m.mu_i * m.Y_M);
  const double ps = p > p_zero ? p : p_zero;
  const double y = m.Y_i0 + m.mu_i * ps / (1.0 + m.mu_i * ps / dy);
  return p > p_zero ? (y > 0.0 ? y : 0.0) : 0.0;
}

inline double coulomb_damaged(double p, const Material &m)
{
  double y = m.Y_d0 + m.mu_d * p;
  if (y > m.Y_d_lim) y = m.Y_d_lim;
  return y > 0.0 ? y : 0.0;
}

//! von Mises yield stress (Pa) of the material's strength model
inline double yield_stress(double p, double D, const Material &m)
{
  if (m.strength == STR_COLLINS) {
    const double yi = lundborg_intact(p, m);
    const double yd = coulomb_damaged(p, m);
    const double d = D < 0.0 ? 0.0 : (D > 1.0 ? 1.0 : D);
    double y = (1.0 - d) * yi + d * yd;
    if (yd > yi) y = yi;
    return y > 0.0 ? y : 0.0;
  }
  if (m.strength == STR_LINEAR_PLASTIC) return m.yield_stress;
  if (m.strength == STR_ELASTIC) return std::numeric_limits<double>::infinity();
  return 0.0;
}

//! Ivanov failure strain eps_f = max(eps_fc, B (p - p_c))
inline double failure_strain(double p, const Material &m)
{
  const double f = m.B * (p - m.p_c);
  return f > m.eps_fc ? f : m.eps_fc;
}

//! splitmix64 finaliser of z + golden (rubblebridge.physics.fracture.splitmix64)
inline uint64_t splitmix64(uint64_t z)
{
  z += 0x9E3779B97F4A7C15ULL;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

//! uniform number in (0, 1) of a particle id (1-based) and seed
inline double flaw_uniform(uint64_t id, double seed)
{
  const uint64_t z = splitmix64(id ^ splitmix64(static_cast<uint64_t>(seed)));
  return (static_cast<double>(z >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}

//! Young's modulus 9 K G / (3 K + G), K = rho0 C1^2
inline double young_modulus(const Material &m)
{
  const double K = m.rho0 * m.C1 * m.C1;
  return 9.0 * K * m.G / (3.0 * K + m.G);
}

//! weakest flaw strain (-ln u / (k V))^(1/m) of particle id with grain volume V (m^3)
inline double weakest_flaw_strain(uint64_t id, double V, const Material &m)
{
  return std::pow(-std::log(flaw_uniform(id, m.flaw_seed)) / (m.weibull_k * V), 1.0 / m.weibull_m);
}

//! flaws per particle max(1, ln N)
inline double flaws_total(double n)
{
  const double l = std::log(n > 1.0 ? n : 1.0);
  return l > 1.0 ? l : 1.0;
}

//! active flaws at strain eps: 0 below eps_min, else min(n_tot, 1 + k V (eps^m - eps_min^m))
inline double active_flaws(double eps, double eps_min, double V, double n_tot, const Material &m)
{
  if (!(eps >= eps_min)) return 0.0;
  const double g = 1.0 + m.weibull_k * V * (std::pow(eps > 0.0 ? eps : 0.0, m.weibull_m) - std::pow(eps_min, m.weibull_m));
  return n_tot < g ? n_tot : g;
}

//! largest eigenvalue of S - p I (S symmetric in 6-storage; trigonometric closed form)
inline double max_principal(const double *s, double p)
{
  const double a00 = s[0], a11 = s[1], a22 = s[2], a01 = s[3], a02 = s[4], a12 = s[5];
  const double q = (a00 + a11 + a22) / 3.0;
  const double p1 = a01 * a01 + a02 * a02 + a12 * a12;
  const double b00 = a00 - q, b11 = a11 - q, b22 = a22 - q;
  const double p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1;
  const double pp = std::sqrt(p2 / 6.0);
  if (!(pp > 0.0)) return q - p;
  const double inv = 1.0 / pp;
  const double c00 = b00 * inv, c11 = b11 * inv, c22 = b22 * inv, c01 = a01 * inv, c02 = a02 * inv, c12 = a12 * inv;
  const double det = c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02);
  double r = 0.5 * det;
  r = r < -1.0 ? -1.0 : (r > 1.0 ? 1.0 : r);
  const double phi = std::acos(r) / 3.0;
  return q + 2.0 * pp * std::cos(phi) - p;
}

//! longitudinal wave speed of the reference state sqrt((K + 4 G / 3) / rho0)
inline double reference_longitudinal_speed(const Material &m)
{
  return std::sqrt((m.rho0 * m.C1 * m.C1 + 4.0 * m.G / 3.0) / m.rho0);
}

/*! damage after one step's tensile failure (rubblebridge.physics.fracture.tensile_damage):
 *  p_eos the undamaged EOS pressure, s the deviatoric stress (6-storage), dt the step, h the
 *  smoothing length, eps_min / V / n_tot the particle's flaws (grady-kipp) */
inline double tensile_damage(double d, double p_eos, const double *s, double dt, double h, double eps_min,
                             double V, double n_tot, const Material &m)
{
  if (m.tensile == TEN_NONE) return d;
  if (m.tensile == TEN_PMIN) return p_eos < -m.tensile_strength ? 1.0 : d;
  const double s1 = max_principal(s, p_eos);
  if (m.tensile == TEN_PRINCIPAL) return s1 > m.tensile_strength ? 1.0 : d;
  const double eps = s1 / young_modulus(m);
  const double cap = active_flaws(eps, eps_min, V, n_tot, m) / n_tot;
  if (!(cap > d)) return d;
  const double grow = m.crack_speed * reference_longitudinal_speed(m) * dt / h;
  const double c = std::cbrt(d) + grow;
  const double grown = c * c * c;
  return cap < grown ? cap : grown;
}

//! S:S of a symmetric tensor in 6-storage
inline double ddot6(const double *s)
{
  return s[0] * s[0] + s[1] * s[1] + s[2] * s[2] + 2.0 * (s[3] * s[3] + s[4] * s[4] + s[5] * s[5]);
}

/*! Radial return of s onto the von Mises surface of radius y; returns the plastic strain
 *  increment (sigma_eq - Y) / (3 G) (0 when elastic). */
inline double radial_return(double *s, double y, double G)
{
  const double seq = std::sqrt(1.5 * ddot6(s));
  if (!(seq > y)) return 0.0;
  double f = seq > 0.0 ? y / seq : 0.0;
  if (!std::isfinite(f)) f = 1.0;
  for (int k = 0; k < 6; k++) s[k] *= f;
  return (seq - (y < seq ? y : seq)) / (3.0 * G);
}

/*! dS/dt = 2 G dev(eps_dot) + S Omega^T + Omega S for the velocity gradient L (row-major
 *  L[3a+b] = dv_a/dx_b); S and the result in 6-storage. */
inline void jaumann_rate(const double *s6, const double *L, double G, double *out)
{
  double S[3][3] = {{s6[0], s6[3], s6[4]}, {s6[3], s6[1], s6[5]}, {s6[4], s6[5], s6[2]}};
  double eps[3][3], om[3][3];
  for (int a = 0; a < 3; a++)
    for (int b = 0; b < 3; b++) {
      eps[a][b] = 0.5 * (L[3 * a + b] + L[3 * b + a]);
      om[a][b] = 0.5 * (L[3 * a + b] - L[3 * b + a]);
    }
  const double tr = (eps[0][0] + eps[1][1] + eps[2][2]) / 3.0;
  double r[3][3];
  for (int a = 0; a < 3; a++)
    for (int b = 0; b < 3; b++) {
      double so = 0.0, os = 0.0;
      for (int c = 0; c < 3; c++) {
        so += S[a][c] * om[b][c];
        os += om[a][c] * S[c][b];
      }
      r[a][b] = 2.0 * G * (eps[a][b] - (a == b ? tr : 0.0)) + so + os;
    }
  out[0] = r[0][0]; out[1] = r[1][1]; out[2] = r[2][2];
  out[3] = r[0][1]; out[4] = r[0][2]; out[5] = r[1][2];
}

//! sqrt(2/3 eps:eps) of the symmetric part of L
inline double equivalent_strain_rate(const double *L)
{
  double s = 0.0;
  for (int a = 0; a < 3; a++)
    for (int b = 0; b < 3; b++) {
      const double e = 0.5 * (L[3 * a + b] + L[3 * b + a]);
      s += e * e;
    }
  return std::sqrt(2.0 / 3.0 * s);
}

/*! Kernel-gradient correction (MODEL.md section 8): L <- L M^-1 with
 *  M = sum_j V_j (x_j - x_i) (x) grad_i W_ij. Returns false (L unchanged: plain gradient)
 *  when M is near-singular: det(M) <= DET_REL (||M||_F / sqrt 3)^3 (a rank-deficient M, e.g.
 *  one or two neighbours, has a round-off determinant of either sign and a meaningless
 *  adjugate) or ||M||_F ||M^-1||_F > kappa_max. */
constexpr double DET_REL = 1e-3;

inline bool correct_gradient(double *L, const double *M, double kappa_max)
{
  double nm = 0.0;
  for (int k = 0; k < 9; k++) nm += M[k] * M[k];
  const double sc = std::sqrt(nm) / std::sqrt(3.0);
  const double c00 = M[4] * M[8] - M[5] * M[7];
  const double c01 = M[5] * M[6] - M[3] * M[8];
  const double c02 = M[3] * M[7] - M[4] * M[6];
  const double det = M[0] * c00 + M[1] * c01 + M[2] * c02;
  if (!(det > DET_REL * sc * sc * sc)) return false;
  double inv[9];
  inv[0] = c00 / det;
  inv[1] = (M[2] * M[7] - M[1] * M[8]) / det;
  inv[2] = (M[1] * M[5] - M[2] * M[4]) / det;
  inv[3] = c01 / det;
  inv[4] = (M[0] * M[8] - M[2] * M[6]) / det;
  inv[5] = (M[2] * M[3] - M[0] * M[5]) / det;
  inv[6] = c02 / det;
  inv[7] = (M[1] * M[6] - M[0] * M[7]) / det;
  inv[8] = (M[0] * M[4] - M[1] * M[3]) / det;
  double ni = 0.0;
  for (int k = 0; k < 9; k++) ni += inv[k] * inv[k];
  if (!(std::sqrt(nm) * std::sqrt(ni) <= kappa_max)) return false;
  double out[9];
  for (int a = 0; a < 3; a++)
    for (int b = 0; b < 3; b++) {
      double s = 0.0;
      for (int c = 0; c < 3; c++) s += L[3 * a + c] * inv[3 * c + b];
      out[3 * a + b] = s;
    }
  for (int k = 0; k < 9; k++) L[k] = out[k];
  return true;
}

}    // namespace RubbleBridge

#endif
