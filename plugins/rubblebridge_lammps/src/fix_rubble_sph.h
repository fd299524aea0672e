/* rubblebridge LAMMPS plugin: fix rubble/sph, the state and time integration of the SPH solid.
 *
 *   fix ID all rubble/sph cfl C dt_force K erosion 0|1 [held GROUP]
 *   fix_modify ID tstop T      # land exactly on time T (s); the run stops there
 *
 * Holds the whole material state per atom (density, energy, deviatoric stress, plastic strain,
 * damage, geometric strain, eroded and held flags, the rates of the last evaluation and the
 * predicted state; see rubble_state.h), migrates it with the atoms and writes it to restart
 * files, so that a restart continues the same run. Leapfrog as the reference solver: kick
 * (rho, e, S, v) by dt/2 with the rates at t_n, drift x by dt, predict to t_{n+1}
 * (radial return on the prediction), evaluate (pair rubble/sph, then any force fixes such as
 * fix external gravity), second half kick, radial return with plastic strain and Ivanov damage,
 * erosion (rates re-evaluated when particles erode), Courant step
 * dt = min(cfl h / (c + |v|), dt_force sqrt(h / |a|)) over non-eroded atoms.
 * Global vector: time (s), dt (s), e_ext (J, work done by held particles), gradient fallbacks,
 * eroded atoms, unclipped next dt (s). */
#ifndef LMP_FIX_RUBBLE_SPH_H
#define LMP_FIX_RUBBLE_SPH_H

#include "fix.h"

namespace LAMMPS_NS {

class PairRubbleSPH;

class FixRubbleSPH : public Fix {
 public:
  FixRubbleSPH(class LAMMPS *, int, char **);
  ~FixRubbleSPH() override;
  int setmask() override;
  void init() override;
  void setup(int) override;
  void initial_integrate(int) override;
  void final_integrate() override;
  void end_of_step() override;
  void post_run() override;
  int modify_param(int, char **) override;
  double compute_vector(int) override;
  void reset_dt() override {}

  double memory_usage() override;
  void grow_arrays(int) override;
  void copy_arrays(int, int, int) override;
  void set_arrays(int) override;
  int pack_exchange(int, double *) override;
  int unpack_exchange(int, double *) override;
  int pack_restart(int, double *) override;
  void unpack_restart(int, int) override;
  int size_restart(int) override;
  int maxsize_restart() override;
  void write_restart(FILE *) override;
  void restart(char *) override;
  int pack_forward_comm(int, int *, double *, int, int *) override;
  void unpack_forward_comm(int, int, double *) override;

  double **state;    // nmax x NSLOT
  int erosion;

 private:
  PairRubbleSPH *pair;
  double cfl, dt_force;
  int heldbit;
  double t, tstop, dt_raw, e_ext_local;
  int initialized, landing;

  void init_atom(int);
  void start();
  void plastic(int i, bool final);
  //! v, rho, e, S += half * rates (held atoms: a = 0, their work booked); a: the acceleration used
  void half_kick(int i, double half, double *a);
  void compute_dt_raw();
  void apply_dt();
};

}    // namespace LAMMPS_NS

#endif
