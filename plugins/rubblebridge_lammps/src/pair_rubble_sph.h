/* rubblebridge LAMMPS plugin: pair style rubble/sph (MODEL.md sections 7-8).
 *
 *   pair_style rubble/sph alpha beta eta correction kappa_max
 *   pair_coeff I I eos strength rho0 gamma C1 S1 G Y_i0 mu_i Y_M Y_d0 mu_d Y_d_lim eps_fc B p_c eps_ero yield_stress
 *
 * Evaluates, on the predicted state held by fix rubble/sph, every SPH rate of the
 * updated-Lagrangian solid: continuity, symmetric momentum and energy with Monaghan
 * viscosity, the (corrected) velocity gradient, Jaumann deviatoric stress rate, equivalent
 * strain rate. Needs atom_style smd (rmass = mass, radius = smoothing length h), newton off. */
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
  FixRubbleSPH *fix;

 protected:
  void allocate();
  int nmax_tmp;
  double **tmp;    // per atom: a(3) drho de L(9) M(9)
};

}    // namespace LAMMPS_NS

#endif
