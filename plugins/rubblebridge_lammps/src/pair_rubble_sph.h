/* rubblebridge LAMMPS plugin: pair style rubble/sph (MODEL.md sections 7-8).
 *
 *   pair_style rubble/sph alpha beta eta correction kappa_max [gravity G zeta rc]
 *   pair_coeff I I eos strength rho0 gamma C1 S1 G Y_i0 mu_i Y_M Y_d0 mu_d Y_d_lim eps_fc B p_c eps_ero yield_stress
 *
 * Evaluates, on the predicted state held by fix rubble/sph, every SPH rate of the
 * updated-Lagrangian solid: continuity, symmetric momentum and energy with Monaghan
 * viscosity, the (corrected) velocity gradient, Jaumann deviatoric stress rate, equivalent
 * strain rate. Needs atom_style smd (rmass = mass, radius = smoothing length h), newton off.
 *
 * With the keyword gravity, also the short-range part of the self-gravity of the point masses
 * (Plummer softening zeta, m^2), split smoothly at rc (m, <= 2 hmax: inside the neighbour list):
 *   a_i^near   = -G sum_j m_j S(r_ij) x_ij / (r_ij^2 + zeta)^(3/2)
 *   phi_i^near = -G sum_j m_j S(r_ij) / (r_ij^2 + zeta)^(1/2)
 * S = 1 for r <= rc/2, 1 - (6t^5 - 15t^4 + 10t^3), t = 2r/rc - 1, on rc/2 < r < rc, 0 beyond
 * (C2), over every pair, eroded atoms included. Stored per atom in the fix (slots GN0..GNPHI),
 * not added to the force: the gravity coupling (fix external) applies it with the long-range
 * rest, which varies on the scale rc and is held between tree evaluations. */
#ifndef LMP_PAIR_RUBBLE_SPH_H
#define LMP_PAIR_RUBBLE_SPH_H

#include "pair.h"
#include "rubble_material.h"

#include <vector>

namespace LAMMPS_NS {

class FixRubbleSPH;

class PairRubbleSPH : public Pair {
 public:
  PairRubbleSPH(class LAMMPS *);
  ~PairRubbleSPH() override;
  void compute(int, int) override;
  void settings(int, char **) override;
  void coeff(int, char **) override;
  void init_style() override;
  double init_one(int, int) override;
  void *extract(const char *, int &) override;

  //! the rates on the predicted state (fix slots), adding the pair force to atom->f
  void evaluate();

  std::vector<RubbleBridge::Material> mat;    // by atom type (index 0 unused)
  double alpha, beta, eta, kappa_max;
  int correction;
  int has_strength;
  double hmax;
  //! short-range self-gravity (keyword gravity G zeta rc): 0 = off
  int gravity;
  double grav_G, grav_zeta, grav_rc;
  FixRubbleSPH *fix;

 protected:
  void allocate();
  int nmax_tmp;
  double **tmp;    // per atom: a(3) drho de L(9) M(9)
};

}    // namespace LAMMPS_NS

#endif
