/* rubblebridge LAMMPS plugin: pair style rubble/sph. See pair_rubble_sph.h and MODEL.md.
 *
 * Notation (as in the reference solver, plugins/rubblebridge_reference/_solver.py):
 * x_ij = x_i - x_j, v_ij = v_i - v_j, h_ij = (h_i + h_j) / 2, gW_ij = dW/dr(r, h_ij) x_ij / r,
 * V_j = m_j / rho_j, sigma = S - p I, T_ij = sigma_i / rho_i^2 + sigma_j / rho_j^2 - Pi_ij I:
 *   drho_i/dt = sum_j m_j v_ij . gW_ij
 *   dv_i/dt   = sum_j m_j T_ij . gW_ij
 *   de_i/dt   = -1/2 sum_j m_j v_ij . T_ij . gW_ij
 *   L_i       = -sum_j V_j v_ij (x) gW_ij,   M_i = -sum_j V_j x_ij (x) gW_ij,   L_i <- L_i M_i^-1
 * Monaghan viscosity mu_ij = h_ij v_ij.x_ij / (r^2 + (eta h_ij)^2) for v_ij.x_ij < 0,
 * Pi_ij = (-alpha c_ij mu_ij + beta mu_ij^2) / rho_ij with pair means c_ij, rho_ij.
 * Cubic B-spline kernel, 3-D constant 1/pi, support 2 h_ij. */

#include "pair_rubble_sph.h"
#include "fix_rubble_sph.h"
#include "rubble_state.h"

#include "atom.h"
#include "comm.h"
#include "error.h"
#include "force.h"
#include "memory.h"
#include "modify.h"
#include "neigh_list.h"
#include "neighbor.h"
#include "utils.h"

#include <cmath>
#include <cstring>

using namespace LAMMPS_NS;
using namespace RubbleBridge;

static constexpr int NTMP = 23;

//! sigma / rho^2 = (S - p I) / rho^2 of the predicted state (6-storage)
static inline void stress_over_rho2(const double *s, double *A)
{
  const double r2 = 1.0 / (s[RHOP] * s[RHOP]);
  for (int k = 0; k < 3; k++) A[k] = (s[SP0 + k] - s[P]) * r2;
  for (int k = 3; k < 6; k++) A[k] = s[SP0 + k] * r2;
}

PairRubbleSPH::PairRubbleSPH(LAMMPS *lmp) : Pair(lmp)
{
  single_enable = 0;
  restartinfo = 0;
  one_coeff = 0;
  manybody_flag = 1;
  no_virial_fdotr_compute = 1;
  alpha = 1.0;
  beta = 2.0;
  eta = 0.1;
  correction = 1;
  kappa_max = 100.0;
  has_strength = 1;
  hmax = 0.0;
  gravity = 0;
  grav_G = grav_zeta = grav_rc = 0.0;
  fix = nullptr;
  nmax_tmp = 0;
  tmp = nullptr;
}

PairRubbleSPH::~PairRubbleSPH()
{
  memory->destroy(tmp);
  if (allocated) {
    memory->destroy(setflag);
    memory->destroy(cutsq);
  }
}

void PairRubbleSPH::allocate()
{
  allocated = 1;
  const int n = atom->ntypes;
  memory->create(setflag, n + 1, n + 1, "pair:setflag");
  for (int i = 1; i <= n; i++)
    for (int j = i; j <= n; j++) setflag[i][j] = 0;
  memory->create(cutsq, n + 1, n + 1, "pair:cutsq");
  mat.assign(n + 1, Material());
}

void PairRubbleSPH::settings(int narg, char **arg)
{
  if (narg != 5 && !(narg == 9 && strcmp(arg[5], "gravity") == 0))
    error->all(FLERR, "Illegal pair_style rubble/sph command: expected alpha beta eta correction kappa_max "
               "[gravity G zeta rc]");
  alpha = utils::numeric(FLERR, arg[0], false, lmp);
  beta = utils::numeric(FLERR, arg[1], false, lmp);
  eta = utils::numeric(FLERR, arg[2], false, lmp);
  correction = utils::inumeric(FLERR, arg[3], false, lmp);
  kappa_max = utils::numeric(FLERR, arg[4], false, lmp);
  if (alpha < 0.0 || beta < 0.0 || eta <= 0.0 || kappa_max <= 0.0)
    error->all(FLERR, "pair_style rubble/sph: need alpha >= 0, beta >= 0, eta > 0, kappa_max > 0");
  gravity = 0;
  if (narg == 9) {
    grav_G = utils::numeric(FLERR, arg[6], false, lmp);
    grav_zeta = utils::numeric(FLERR, arg[7], false, lmp);
    grav_rc = utils::numeric(FLERR, arg[8], false, lmp);
    if (grav_G <= 0.0 || grav_zeta < 0.0 || grav_rc <= 0.0)
      error->all(FLERR, "pair_style rubble/sph gravity: need G > 0, zeta >= 0, rc > 0");
    gravity = 1;
  }
}

void PairRubbleSPH::coeff(int narg, char **arg)
{
  if (narg != 26)
    error->all(FLERR, "Incorrect args for pair_coeff rubble/sph: I I eos strength + 16 numbers + tensile + 5 "
               "numbers (got {})", narg);
  if (!allocated) allocate();
  int ilo, ihi, jlo, jhi;
  utils::bounds(FLERR, arg[0], 1, atom->ntypes, ilo, ihi, error);
  utils::bounds(FLERR, arg[1], 1, atom->ntypes, jlo, jhi, error);
  if (ilo != jlo || ihi != jhi)
    error->all(FLERR, "pair_coeff rubble/sph: materials are per type; give I I (same types twice)");
  Material m;
  if (strcmp(arg[2], "mie-gruneisen") == 0) m.eos = EOS_MIE_GRUNEISEN;
  else if (strcmp(arg[2], "linear") == 0) m.eos = EOS_LINEAR;
  else error->all(FLERR, "pair_coeff rubble/sph: unknown eos {}", arg[2]);
  if (strcmp(arg[3], "collins") == 0) m.strength = STR_COLLINS;
  else if (strcmp(arg[3], "elastic") == 0) m.strength = STR_ELASTIC;
  else if (strcmp(arg[3], "linear-plastic") == 0) m.strength = STR_LINEAR_PLASTIC;
  else if (strcmp(arg[3], "hydro") == 0) m.strength = STR_HYDRO;
  else error->all(FLERR, "pair_coeff rubble/sph: unknown strength {}", arg[3]);
  double *v[16] = {&m.rho0, &m.gamma, &m.C1, &m.S1, &m.G, &m.Y_i0, &m.mu_i, &m.Y_M,
                   &m.Y_d0, &m.mu_d, &m.Y_d_lim, &m.eps_fc, &m.B, &m.p_c, &m.eps_ero, &m.yield_stress};
  for (int k = 0; k < 16; k++) *v[k] = utils::numeric(FLERR, arg[4 + k], false, lmp);
  if (strcmp(arg[20], "none") == 0) m.tensile = TEN_NONE;
  else if (strcmp(arg[20], "pmin") == 0) m.tensile = TEN_PMIN;
  else if (strcmp(arg[20], "principal") == 0) m.tensile = TEN_PRINCIPAL;
  else if (strcmp(arg[20], "grady-kipp") == 0) m.tensile = TEN_GRADY_KIPP;
  else error->all(FLERR, "pair_coeff rubble/sph: unknown tensile failure {}", arg[20]);
  double *w[5] = {&m.tensile_strength, &m.weibull_k, &m.weibull_m, &m.crack_speed, &m.flaw_seed};
  for (int k = 0; k < 5; k++) *w[k] = utils::numeric(FLERR, arg[21 + k], false, lmp);
  if (m.tensile != TEN_NONE && m.strength != STR_COLLINS)
    error->all(FLERR, "pair_coeff rubble/sph: tensile failure {} needs strength collins", arg[20]);
  if (m.tensile != TEN_NONE && (m.tensile_strength <= 0.0 || m.weibull_k <= 0.0 || m.weibull_m <= 0.0 ||
                                m.crack_speed <= 0.0 || m.flaw_seed < 0.0))
    error->all(FLERR, "pair_coeff rubble/sph: tensile parameters must be > 0 (flaw seed >= 0)");
  if (m.rho0 <= 0.0 || m.C1 <= 0.0 || m.G <= 0.0)
    error->all(FLERR, "pair_coeff rubble/sph: rho0, C1 and G must be > 0");
  for (int i = ilo; i <= ihi; i++) {
    mat[i] = m;
    setflag[i][i] = 1;
  }
}

void PairRubbleSPH::init_style()
{
  if (!atom->rmass_flag || !atom->radius_flag)
    error->all(FLERR, "pair rubble/sph needs per-atom mass and radius (atom_style smd)");
  if (force->newton_pair)
    error->all(FLERR, "pair rubble/sph needs newton off (each rank sums its own atoms' rates)");
  auto fixes = modify->get_fix_by_style("^rubble/sph$");
  if (fixes.size() != 1) error->all(FLERR, "pair rubble/sph needs exactly one fix rubble/sph");
  fix = dynamic_cast<FixRubbleSPH *>(fixes[0]);
  if (!fix) error->all(FLERR, "pair rubble/sph: fix rubble/sph of another build");
  neighbor->add_request(this);

  double hloc = 0.0;
  int sloc = 0;
  for (int i = 0; i < atom->nlocal; i++) {
    if (atom->radius[i] > hloc) hloc = atom->radius[i];
    if (mat[atom->type[i]].has_strength()) sloc = 1;
  }
  MPI_Allreduce(&hloc, &hmax, 1, MPI_DOUBLE, MPI_MAX, world);
  MPI_Allreduce(&sloc, &has_strength, 1, MPI_INT, MPI_MAX, world);
  if (hmax <= 0.0) error->all(FLERR, "pair rubble/sph: smoothing lengths (atom radius) must be > 0");
  if (gravity && grav_rc > 2.0 * hmax * (1.0 + 1e-12))
    error->all(FLERR, "pair rubble/sph gravity: rc = {} exceeds the neighbour cutoff 2 hmax = {}", grav_rc,
               2.0 * hmax);
}

double PairRubbleSPH::init_one(int i, int j)
{
  if (!setflag[i][i] || !setflag[j][j])
    error->all(FLERR, "pair rubble/sph: pair_coeff {0} {0} / {1} {1} missing", i, j);
  setflag[i][j] = 1;
  return 2.0 * hmax;
}

void *PairRubbleSPH::extract(const char *str, int &dim)
{
  dim = 0;
  if (strcmp(str, "hmax") == 0) return (void *) &hmax;
  return nullptr;
}

void PairRubbleSPH::compute(int eflag, int vflag)
{
  ev_init(eflag, vflag);
  evaluate();
}

void PairRubbleSPH::evaluate()
{
  double **x = atom->x;
  double **f = atom->f;
  double *rmass = atom->rmass;
  double *h = atom->radius;
  int *type = atom->type;
  const int nlocal = atom->nlocal;
  const int nall = nlocal + atom->nghost;

  comm->forward_comm(fix);
  double **s = fix->state;

  if (atom->nmax > nmax_tmp) {
    memory->destroy(tmp);
    nmax_tmp = atom->nmax;
    memory->create(tmp, nmax_tmp, NTMP, "pair:rubble_tmp");
  }
  for (int i = 0; i < nall; i++) {
    double *si = s[i];
    const Material &m = mat[type[i]];
    si[P] = pressure(si[RHOP], si[EP], si[DMG], m);
    si[CS] = longitudinal_sound_speed(si[RHOP], si[EP], m);
    for (int k = 0; k < NTMP; k++) tmp[i][k] = 0.0;
    for (int k = GN0; k <= GNPHI; k++) si[k] = 0.0;
  }
  const double grc2 = grav_rc * grav_rc;
  const double grc_inv = gravity ? 1.0 / grav_rc : 0.0;

  const double C = 1.0 / M_PI;
  const int inum = list->inum;
  int *ilist = list->ilist;
  int *numneigh = list->numneigh;
  int **firstneigh = list->firstneigh;
  const bool strong = has_strength != 0;
  const bool corr = strong && correction;
  double A_i[6], A_j[6];

  for (int ii = 0; ii < inum; ii++) {
    const int i = ilist[ii];
    double *si = s[i];
    const bool eroded_i = si[ERODED] != 0.0;
    if (eroded_i && !gravity) continue;
    if (!eroded_i) stress_over_rho2(si, A_i);
    const double vol_i = rmass[i] / si[RHOP];
    double *ti = tmp[i];
    const int *jlist = firstneigh[i];
    const int jnum = numneigh[i];
    for (int jj = 0; jj < jnum; jj++) {
      const int j = jlist[jj] & NEIGHMASK;
      double *sj = s[j];
      const double dx[3] = {x[i][0] - x[j][0], x[i][1] - x[j][1], x[i][2] - x[j][2]};
      const double r2 = dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2];
      if (gravity && r2 < grc2) {
        const double rz2 = r2 + grav_zeta;
        if (rz2 > 0.0) {    // coincident points with zeta = 0 exert no force (as the tree)
          const double u = std::sqrt(r2) * grc_inv;
          double S = 1.0;
          if (u > 0.5) {
            const double t = 2.0 * u - 1.0;
            S = 1.0 - t * t * t * (10.0 + t * (-15.0 + 6.0 * t));
          }
          const double rinv = 1.0 / std::sqrt(rz2);
          const double gp = grav_G * S * rinv;             // G S / r_z
          const double ga = gp * rinv * rinv;              // G S / r_z^3
          const double mj = rmass[j];
          for (int k = 0; k < 3; k++) si[GN0 + k] -= mj * ga * dx[k];
          si[GNPHI] -= mj * gp;
          if (j < nlocal) {
            const double mi = rmass[i];
            for (int k = 0; k < 3; k++) sj[GN0 + k] += mi * ga * dx[k];
            sj[GNPHI] -= mi * gp;
          }
        }
      }
      if (eroded_i || sj[ERODED] != 0.0) continue;
      const double hij = 0.5 * (h[i] + h[j]);
      if (r2 >= 4.0 * hij * hij || r2 <= 0.0) continue;
      const double r = std::sqrt(r2);
      const double q = r / hij;
      const double df = q < 1.0 ? -3.0 * q + 2.25 * q * q : -0.75 * (2.0 - q) * (2.0 - q);
      const double fr = C / (hij * hij * hij * hij) * df / r;
      const double gw[3] = {fr * dx[0], fr * dx[1], fr * dx[2]};
      const double vij[3] = {si[VP0] - sj[VP0], si[VP0 + 1] - sj[VP0 + 1], si[VP0 + 2] - sj[VP0 + 2]};
      const double vgw = vij[0] * gw[0] + vij[1] * gw[1] + vij[2] * gw[2];
      const double vdx = vij[0] * dx[0] + vij[1] * dx[1] + vij[2] * dx[2];
      const double mu = vdx < 0.0 ? hij * vdx / (r2 + (eta * hij) * (eta * hij)) : 0.0;
      const double cb = 0.5 * (si[CS] + sj[CS]);
      const double rb = 0.5 * (si[RHOP] + sj[RHOP]);
      const double pi_ij = (-alpha * cb * mu + beta * mu * mu) / rb;
      stress_over_rho2(sj, A_j);
      double T[6];
      for (int k = 0; k < 6; k++) T[k] = A_i[k] + A_j[k];
      T[0] -= pi_ij;
      T[1] -= pi_ij;
      T[2] -= pi_ij;
      const double fv[3] = {T[0] * gw[0] + T[3] * gw[1] + T[4] * gw[2],
                            T[3] * gw[0] + T[1] * gw[1] + T[5] * gw[2],
                            T[4] * gw[0] + T[5] * gw[1] + T[2] * gw[2]};
      const double qv = vij[0] * fv[0] + vij[1] * fv[1] + vij[2] * fv[2];
      const double mi = rmass[i], mj = rmass[j];
      const bool jown = j < nlocal;
      double *tj = tmp[j];
      ti[3] += mj * vgw;
      ti[0] += mj * fv[0];
      ti[1] += mj * fv[1];
      ti[2] += mj * fv[2];
      ti[4] += -0.5 * mj * qv;
      if (jown) {
        tj[3] += mi * vgw;
        tj[0] -= mi * fv[0];
        tj[1] -= mi * fv[1];
        tj[2] -= mi * fv[2];
        tj[4] += -0.5 * mi * qv;
      }
      if (strong) {
        const double wj = -rmass[j] / sj[RHOP];
        const double wi = -vol_i;
        for (int a = 0; a < 3; a++)
          for (int b = 0; b < 3; b++) {
            const double o = vij[a] * gw[b];
            ti[5 + 3 * a + b] += wj * o;
            if (jown) tj[5 + 3 * a + b] += wi * o;
          }
        if (corr)
          for (int a = 0; a < 3; a++)
            for (int b = 0; b < 3; b++) {
              const double o = dx[a] * gw[b];
              ti[14 + 3 * a + b] += wj * o;
              if (jown) tj[14 + 3 * a + b] += wi * o;
            }
      }
    }
  }

  for (int i = 0; i < nlocal; i++) {
    double *si = s[i];
    double *ti = tmp[i];
    const Material &m = mat[type[i]];
    const double mi = rmass[i];
    for (int k = 0; k < 3; k++) {
      const double fk = mi * ti[k];
      si[FP0 + k] = fk;
      f[i][k] += fk;
    }
    si[DRHO] = ti[3];
    si[DE] = ti[4];
    si[FALLBACK] = 0.0;
    for (int k = 0; k < 6; k++) si[DS0 + k] = 0.0;
    if (strong) {
      double *L = ti + 5;
      if (corr && si[ERODED] == 0.0 && !correct_gradient(L, ti + 14, kappa_max)) si[FALLBACK] = 1.0;
      if (m.has_strength()) jaumann_rate(si + SP0, L, m.G, si + DS0);
      si[GEORATE] = equivalent_strain_rate(L);
    } else {
      si[GEORATE] = fix->erosion ? std::sqrt(2.0 / 3.0) * std::fabs(si[DRHO] / si[RHOP]) / std::sqrt(3.0) : 0.0;
    }
  }
}
