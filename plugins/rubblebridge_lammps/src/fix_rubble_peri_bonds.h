/* rubblebridge LAMMPS plugin: fix rubble/peri/bonds, the energy of the bonds pair peri/pmb breaks.
 *
 *   fix ID GROUP rubble/peri/bonds c11 delta11 c12 delta12 ... cNN deltaNN
 *
 * (the micromodulus c, Pa m^-4... as in pair_coeff, and the horizon delta, m, of every type pair
 * i <= j, in the order 11 12 .. 1N 22 .. NN). pair peri/pmb breaks the bond direction i -> j
 * (stored by atom i in the partner list of the PERI_NEIGH fix) inside its force evaluation of
 * step n, after it added the bond's force and energy at x^n: the bond is in PE(x^n) and in the
 * kicks around step n, and absent from step n+1 on. This fix copies the partner flags of every
 * local atom before the force evaluation (pre_force) and compares them after the step
 * (end_of_step): for each direction broken in step n it tallies, in J,
 *
 *   stored  w = V_i * (1/2) (1/2) rk dr,  rk = c V_j lambda s, s = dr / r0, dr = r - r0
 *               (the pair's own per-direction energy, lambda its horizon volume scale;
 *                the two directions of a bond sum to 1/2 c lambda s^2 r0 V_i V_j)
 *   kick    W = V_i dtf f_b . (v_i^n + v_i^{n+1/2}) / 2   (the kinetic energy the bond's last force
 *               gives atom i in the half kick after step n; atoms of GROUP only, the atoms fix nve
 *               integrates; f_b = the bond's force density on i, v^{n+1/2} = v^n + dtf f_i / rho_i)
 *
 * and the energy the break takes out of KE + PE is w - W (to the integrator's second order).
 * The partner arrays are read through Fix::pack_restart of PERI_NEIGH (a virtual of fix.h;
 * format [size, npartner, (tag, r0) x npartner, vinter, wvolume] for PMB), so no PERI header
 * is needed. Each direction is owned by one rank (the owner of i): the sums over ranks count
 * every bond once (as its two halves).
 *
 * Global vector (summed over ranks; bonds broken in steps before the current one, i.e. those
 * no longer in PE):
 *   [0] e_fracture (J) = sum (w - W)     [1] e_stored (J) = sum w      [2] broken bonds (directions / 2)
 *   [3] energy of the intact bonds at the current positions (J; the pair's expression, for checks)
 *   [4] bonds broken in the step just taken (directions / 2; in PE still) */
#ifndef LMP_FIX_RUBBLE_PERI_BONDS_H
#define LMP_FIX_RUBBLE_PERI_BONDS_H

#include "fix.h"

#include <vector>

namespace LAMMPS_NS {

class FixRubblePeriBonds : public Fix {
 public:
  FixRubblePeriBonds(class LAMMPS *, int, char **);
  int setmask() override;
  void init() override;
  void setup_pre_force(int) override;
  void setup(int) override;
  void pre_force(int) override;
  void end_of_step() override;
  double compute_vector(int) override;
  void write_restart(FILE *) override;
  void restart(char *) override;

 private:
  Fix *peri;                       // the PERI_NEIGH fix of pair peri/pmb
  int ntypes;
  std::vector<double> cmat, dmat;  // (ntypes+1)^2: micromodulus c and horizon delta per type pair
  std::vector<double> buf;         // one atom's pack_restart record
  std::vector<int> start;          // per local atom: offset of its partner flags in tags
  std::vector<double> tags;        // partner tags before the force evaluation (0 = broken)
  // committed: bonds broken before the current step; pending: broken in the step just taken
  double e_frac, e_stored, n_broken, p_frac, p_stored, p_broken;

  void snapshot_partners();
  void tally_broken();
  int pack(int i);
  double bond_energy_now();
};

}    // namespace LAMMPS_NS

#endif
