/* rubblebridge LAMMPS plugin: fix rubble/peri/bonds. See fix_rubble_peri_bonds.h. */

#include "fix_rubble_peri_bonds.h"

#include "atom.h"
#include "comm.h"
#include "domain.h"
#include "error.h"
#include "force.h"
#include "lattice.h"
#include "modify.h"
#include "update.h"
#include "utils.h"

#include <cmath>

using namespace LAMMPS_NS;
using namespace FixConst;

static constexpr int NGLOBAL = 6;

FixRubblePeriBonds::FixRubblePeriBonds(LAMMPS *lmp, int narg, char **arg) :
    Fix(lmp, narg, arg), peri(nullptr), ntypes(atom->ntypes), e_frac(0.0), e_stored(0.0), n_broken(0.0),
    p_frac(0.0), p_stored(0.0), p_broken(0.0)
{
  if (!atom->peri_flag) error->all(FLERR, "fix rubble/peri/bonds needs atom_style peri");
  const int n = ntypes;
  if (narg != 3 + n * (n + 1))
    error->all(FLERR, "fix rubble/peri/bonds: need c and delta for each of the {} type pairs i <= j ({} values), "
               "got {}", n * (n + 1) / 2, n * (n + 1), narg - 3);
  cmat.assign((n + 1) * (n + 1), 0.0);
  dmat.assign((n + 1) * (n + 1), 0.0);
  int iarg = 3;
  for (int i = 1; i <= n; i++)
    for (int j = i; j <= n; j++) {
      const double c = utils::numeric(FLERR, arg[iarg++], false, lmp);
      const double d = utils::numeric(FLERR, arg[iarg++], false, lmp);
      if (c < 0.0 || d <= 0.0) error->all(FLERR, "fix rubble/peri/bonds: need c >= 0 and delta > 0");
      cmat[i * (n + 1) + j] = cmat[j * (n + 1) + i] = c;
      dmat[i * (n + 1) + j] = dmat[j * (n + 1) + i] = d;
    }
  vector_flag = 1;
  size_vector = 5;
  global_freq = 1;
  extvector = 0;
  restart_global = 1;
}

int FixRubblePeriBonds::setmask()
{
  return PRE_FORCE | END_OF_STEP;
}

void FixRubblePeriBonds::init()
{
  if (!force->pair_match("peri/pmb", 1))
    error->all(FLERR, "fix rubble/peri/bonds: needs pair_style peri/pmb (its bond energy expression)");
  auto fixes = modify->get_fix_by_style("^PERI_NEIGH");
  if (fixes.empty()) error->all(FLERR, "fix rubble/peri/bonds: no PERI_NEIGH fix (define the pair first)");
  peri = fixes[0];
  if (domain->lattice == nullptr || domain->lattice->xlattice <= 0.0)
    error->all(FLERR, "fix rubble/peri/bonds: needs the lattice of pair peri");
}

/* one atom's partner record from PERI_NEIGH: [size, npartner, (tag, r0) x npartner, vinter, wvolume] */
int FixRubblePeriBonds::pack(int i)
{
  const int mx = peri->maxsize_restart();
  if ((int) buf.size() < mx) buf.resize(mx);
  const int m = peri->pack_restart(i, buf.data());
  const int np = static_cast<int>(buf[1]);
  if (np < 0 || m != 2 * np + 4 || static_cast<int>(buf[0]) != m)
    error->one(FLERR, "fix rubble/peri/bonds: PERI_NEIGH restart record of {} values for {} partners is not the "
               "PMB layout [size, n, (tag, r0) x n, vinter, wvolume]", m, np);
  return np;
}

void FixRubblePeriBonds::snapshot_partners()
{
  const int nlocal = atom->nlocal;
  start.assign(nlocal + 1, 0);
  tags.clear();
  for (int i = 0; i < nlocal; i++) {
    const int np = pack(i);
    start[i] = (int) tags.size();
    for (int k = 0; k < np; k++) tags.push_back(buf[2 + 2 * k]);
  }
  start[nlocal] = (int) tags.size();
}

namespace {
struct Direction {
  double w;      // the pair's energy of this direction (J)
  double fb[3];  // its force density on atom i
};
}    // namespace

static Direction direction(LAMMPS *lmp, const std::vector<double> &cmat, const std::vector<double> &dmat, int n,
                           int i, int j, double r0)
{
  // the expression of PairPeriPMB::compute (bond part), per direction i -> j
  Atom *atom = lmp->atom;
  Domain *domain = lmp->domain;
  double **x = atom->x;
  const double *vfrac = atom->vfrac;
  const int it = atom->type[i], jt = atom->type[j];
  const double half_lc = 0.5 * domain->lattice->xlattice;
  double delx = x[i][0] - x[j][0], dely = x[i][1] - x[j][1], delz = x[i][2] - x[j][2];
  if (domain->xperiodic || domain->yperiodic || domain->zperiodic) domain->minimum_image(FLERR, delx, dely, delz);
  const double rsq = delx * delx + dely * dely + delz * delz;
  const double delta = dmat[it * (n + 1) + jt];
  const double r = sqrt(rsq);
  double dr = r - r0;
  if (fabs(dr) < 2.2204e-016) dr = 0.0;
  double vfrac_scale = 1.0;
  if (fabs(r0 - delta) <= half_lc)
    vfrac_scale = (-1.0 / (2 * half_lc)) * r0 + (1.0 + ((delta - half_lc) / (2 * half_lc)));
  const double stretch = dr / r0;
  const double rk = (cmat[it * (n + 1) + jt] * vfrac[j]) * vfrac_scale * stretch;
  const double fbond = r > 0.0 ? -(rk / r) : 0.0;
  const double evdwl = 0.5 * rk * dr;
  Direction d;
  d.w = vfrac[i] * 0.5 * evdwl;    // the pair tallies 0.5 evdwl (an energy density of atom i)
  d.fb[0] = delx * fbond;
  d.fb[1] = dely * fbond;
  d.fb[2] = delz * fbond;
  return d;
}

void FixRubblePeriBonds::tally_broken()
{
  const int nlocal = atom->nlocal;
  if ((int) start.size() != nlocal + 1)
    error->one(FLERR, "fix rubble/peri/bonds: atom count changed between the partner copy and the tally");
  double **v = atom->v, **f = atom->f;
  const double *rmass = atom->rmass, *vfrac = atom->vfrac;
  const int *mask = atom->mask;
  const double dtf = 0.5 * update->dt * force->ftm2v;
  for (int i = 0; i < nlocal; i++) {
    const int np = pack(i);
    if (np != start[i + 1] - start[i])
      error->one(FLERR, "fix rubble/peri/bonds: partner count of an atom changed within a step");
    for (int k = 0; k < np; k++) {
      const double before = tags[start[i] + k];
      if (before == 0.0 || buf[2 + 2 * k] != 0.0) continue;
      const int j = atom->map(static_cast<tagint>(before));
      if (j < 0) continue;    // partner lost (left the box), not a fracture
      const Direction d = direction(lmp, cmat, dmat, ntypes, i, j, buf[3 + 2 * k]);
      double kick = 0.0;
      if (mask[i] & groupbit) {
        for (int a = 0; a < 3; a++) {
          const double vhalf = v[i][a] + dtf * f[i][a] / rmass[i];
          kick += d.fb[a] * 0.5 * (v[i][a] + vhalf);
        }
        kick *= vfrac[i] * dtf;
      }
      p_stored += d.w;
      p_frac += d.w - kick;
      p_broken += 0.5;
    }
  }
}

double FixRubblePeriBonds::bond_energy_now()
{
  double e = 0.0;
  for (int i = 0; i < atom->nlocal; i++) {
    const int np = pack(i);
    for (int k = 0; k < np; k++) {
      if (buf[2 + 2 * k] == 0.0) continue;
      const int j = atom->map(static_cast<tagint>(buf[2 + 2 * k]));
      if (j < 0) continue;
      e += direction(lmp, cmat, dmat, ntypes, i, j, buf[3 + 2 * k]).w;
    }
  }
  return e;
}

void FixRubblePeriBonds::setup_pre_force(int)
{
  snapshot_partners();
}

void FixRubblePeriBonds::setup(int)
{
  // a force evaluation in the set-up of a run is step n's again (the next kick uses it)
  tally_broken();
}

void FixRubblePeriBonds::pre_force(int)
{
  snapshot_partners();
}

void FixRubblePeriBonds::end_of_step()
{
  e_frac += p_frac;
  e_stored += p_stored;
  n_broken += p_broken;
  p_frac = p_stored = p_broken = 0.0;
  tally_broken();
}

double FixRubblePeriBonds::compute_vector(int n)
{
  double one = 0.0;
  switch (n) {
    case 0: one = e_frac; break;
    case 1: one = e_stored; break;
    case 2: one = n_broken; break;
    case 3: one = bond_energy_now(); break;
    case 4: one = p_broken; break;
    default: return 0.0;
  }
  double all = 0.0;
  MPI_Allreduce(&one, &all, 1, MPI_DOUBLE, MPI_SUM, world);
  return all;
}

void FixRubblePeriBonds::write_restart(FILE *fp)
{
  double mine[NGLOBAL] = {e_frac, e_stored, n_broken, p_frac, p_stored, p_broken};
  double list[NGLOBAL];
  MPI_Allreduce(mine, list, NGLOBAL, MPI_DOUBLE, MPI_SUM, world);
  if (comm->me == 0) {
    int size = NGLOBAL * sizeof(double);
    fwrite(&size, sizeof(int), 1, fp);
    fwrite(list, sizeof(double), NGLOBAL, fp);
  }
}

void FixRubblePeriBonds::restart(char *b)
{
  auto *list = (double *) b;
  const bool me0 = comm->me == 0;    // the sums live on rank 0 after a restart
  e_frac = me0 ? list[0] : 0.0;
  e_stored = me0 ? list[1] : 0.0;
  n_broken = me0 ? list[2] : 0.0;
  p_frac = me0 ? list[3] : 0.0;
  p_stored = me0 ? list[4] : 0.0;
  p_broken = me0 ? list[5] : 0.0;
}
