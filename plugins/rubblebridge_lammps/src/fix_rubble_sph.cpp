/* rubblebridge LAMMPS plugin: fix rubble/sph. See fix_rubble_sph.h. */

#include "fix_rubble_sph.h"
#include "pair_rubble_sph.h"
#include "rubble_material.h"
#include "rubble_state.h"

#include "atom.h"
#include "comm.h"
#include "error.h"
#include "force.h"
#include "group.h"
#include "memory.h"
#include "modify.h"
#include "timer.h"
#include "update.h"
#include "utils.h"

#include <cmath>
#include <cstring>
#include <limits>

using namespace LAMMPS_NS;
using namespace FixConst;
using namespace RubbleBridge;

static constexpr int NGLOBAL = 7;

FixRubbleSPH::FixRubbleSPH(LAMMPS *lmp, int narg, char **arg) :
    Fix(lmp, narg, arg), state(nullptr), erosion(1), pair(nullptr), cfl(0.3), dt_force(0.25),
    heldbit(0), t(0.0), tstop(std::numeric_limits<double>::infinity()),
    dt_raw(std::numeric_limits<double>::infinity()), e_ext_local(0.0), initialized(0), landing(0)
{
  if (!atom->rmass_flag || !atom->radius_flag)
    error->all(FLERR, "fix rubble/sph needs per-atom mass and radius (atom_style smd)");
  int iarg = 3;
  while (iarg < narg) {
    if (iarg + 2 > narg) error->all(FLERR, "fix rubble/sph: keyword {} needs a value", arg[iarg]);
    if (strcmp(arg[iarg], "cfl") == 0) cfl = utils::numeric(FLERR, arg[iarg + 1], false, lmp);
    else if (strcmp(arg[iarg], "dt_force") == 0) dt_force = utils::numeric(FLERR, arg[iarg + 1], false, lmp);
    else if (strcmp(arg[iarg], "erosion") == 0) erosion = utils::inumeric(FLERR, arg[iarg + 1], false, lmp);
    else if (strcmp(arg[iarg], "held") == 0) {
      const int g = group->find(arg[iarg + 1]);
      if (g < 0) error->all(FLERR, "fix rubble/sph: no group {}", arg[iarg + 1]);
      heldbit = group->bitmask[g];
    } else error->all(FLERR, "fix rubble/sph: unknown keyword {}", arg[iarg]);
    iarg += 2;
  }
  if (cfl <= 0.0 || dt_force < 0.0) error->all(FLERR, "fix rubble/sph: need cfl > 0 and dt_force >= 0");

  time_integrate = 1;
  time_depend = 1;
  restart_global = 1;
  restart_peratom = 1;
  peratom_flag = 1;
  size_peratom_cols = NSLOT;
  peratom_freq = 1;
  vector_flag = 1;
  size_vector = 6;
  global_freq = 1;
  extvector = 0;
  comm_forward = NFORWARD;

  FixRubbleSPH::grow_arrays(atom->nmax);
  atom->add_callback(Atom::GROW);
  atom->add_callback(Atom::RESTART);
  for (int i = 0; i < atom->nlocal; i++) init_atom(i);
}

FixRubbleSPH::~FixRubbleSPH()
{
  atom->delete_callback(id, Atom::GROW);
  atom->delete_callback(id, Atom::RESTART);
  memory->destroy(state);
}

int FixRubbleSPH::setmask()
{
  return INITIAL_INTEGRATE | FINAL_INTEGRATE | END_OF_STEP;
}

void FixRubbleSPH::init_atom(int i)
{
  double *s = state[i];
  for (int k = 0; k < NSLOT; k++) s[k] = 0.0;
  s[RHO] = atom->vfrac && atom->vfrac[i] > 0.0 ? atom->rmass[i] / atom->vfrac[i] : 0.0;
  s[HELD] = (heldbit && (atom->mask[i] & heldbit)) ? 1.0 : 0.0;
  for (int k = 0; k < 3; k++) s[VFIX0 + k] = atom->v[i][k];
}

void FixRubbleSPH::init()
{
  pair = dynamic_cast<PairRubbleSPH *>(force->pair);
  if (!pair) error->all(FLERR, "fix rubble/sph needs pair_style rubble/sph");
  if (group->count(igroup) != atom->natoms) error->all(FLERR, "fix rubble/sph must be applied to group all");
  if (!initialized) start();
}

void FixRubbleSPH::start()
{
  // first run: the rates at t = 0 are evaluated on the initial state itself
  for (int i = 0; i < atom->nlocal; i++) {
    double *s = state[i];
    for (int k = 0; k < 3; k++) s[VP0 + k] = atom->v[i][k];
    s[RHOP] = s[RHO];
    s[EP] = s[E];
    for (int k = 0; k < 6; k++) s[SP0 + k] = s[S0 + k];
    if (s[HELD] != 0.0)
      for (int k = 0; k < 3; k++) s[VFIX0 + k] = atom->v[i][k];
  }
  initialized = 1;
}

void FixRubbleSPH::setup(int)
{
  compute_dt_raw();
  apply_dt();
}

void FixRubbleSPH::plastic(int i, bool final)
{
  const Material &m = pair->mat[atom->type[i]];
  if (!m.plastic()) return;
  double *s = state[i];
  if (!final) {
    const double p = pressure(s[RHOP], s[EP], s[DMG], m);
    radial_return(s + SP0, yield_stress(p, s[DMG], m), m.G);
    return;
  }
  const double p = pressure(s[RHO], s[E], s[DMG], m);
  const double deps = radial_return(s + S0, yield_stress(p, s[DMG], m), m.G);
  s[EPSP] += deps;
  if (m.strength == STR_COLLINS) {
    double d = s[DMG] + deps / failure_strain(p, m);
    s[DMG] = d < 1.0 ? d : 1.0;
    if (m.tensile != TEN_NONE) {
      // tensile failure of the step; the flaws are a function of the atom id (rubble_material.h)
      double eps_min = 0.0, V = 0.0, n_tot = 1.0;
      if (m.tensile == TEN_GRADY_KIPP) {
        V = atom->rmass[i] / m.rho0;
        eps_min = weakest_flaw_strain(static_cast<uint64_t>(atom->tag[i]), V, m);
        n_tot = flaws_total(static_cast<double>(atom->natoms));
      }
      s[DMG] = tensile_damage(s[DMG], eos_pressure(s[RHO], s[E], m), s + S0, update->dt, atom->radius[i],
                              eps_min, V, n_tot, m);
    }
    // the damage of this step lowers the yield stress: bring S onto the new surface
    radial_return(s + S0, yield_stress(p, s[DMG], m), m.G);
  }
}

void FixRubbleSPH::half_kick(int i, double half, double *a)
{
  double **v = atom->v, **f = atom->f;
  double *s = state[i];
  const double mi = atom->rmass[i];
  for (int k = 0; k < 3; k++) a[k] = f[i][k] / mi;
  if (s[HELD] != 0.0) {
    e_ext_local -= half * (mi * v[i][0] * a[0] + mi * v[i][1] * a[1] + mi * v[i][2] * a[2]);
    a[0] = a[1] = a[2] = 0.0;
  }
  for (int k = 0; k < 3; k++) v[i][k] += half * a[k];
  s[RHO] += half * s[DRHO];
  s[E] += half * s[DE];
  for (int k = 0; k < 6; k++) s[S0 + k] += half * s[DS0 + k];
}

void FixRubbleSPH::initial_integrate(int)
{
  double **x = atom->x, **v = atom->v;
  const double dt = update->dt, half = 0.5 * dt;
  double a[3];
  for (int i = 0; i < atom->nlocal; i++) {
    double *s = state[i];
    half_kick(i, half, a);
    for (int k = 0; k < 3; k++) x[i][k] += dt * v[i][k];
    for (int k = 0; k < 3; k++) s[VP0 + k] = v[i][k] + half * a[k];
    s[RHOP] = s[RHO] + half * s[DRHO];
    s[EP] = s[E] + half * s[DE];
    for (int k = 0; k < 6; k++) s[SP0 + k] = s[S0 + k] + half * s[DS0 + k];
    if (s[HELD] != 0.0)
      for (int k = 0; k < 3; k++) s[VP0 + k] = s[VFIX0 + k];
    plastic(i, false);
    s[GEOOLD] = s[GEORATE];
  }
}

void FixRubbleSPH::final_integrate()
{
  double **v = atom->v;
  const double half = 0.5 * update->dt;
  double a[3];
  for (int i = 0; i < atom->nlocal; i++) {
    double *s = state[i];
    half_kick(i, half, a);
    if (s[HELD] != 0.0)
      for (int k = 0; k < 3; k++) v[i][k] = s[VFIX0 + k];
    plastic(i, true);
    s[GEO] += half * (s[GEOOLD] + s[GEORATE]);
  }
}

void FixRubbleSPH::end_of_step()
{
  t = landing ? tstop : t + update->dt;
  double **v = atom->v, **f = atom->f;
  const int nlocal = atom->nlocal;
  if (erosion) {
    int fresh = 0, any = 0;
    for (int i = 0; i < nlocal; i++) {
      double *s = state[i];
      if (s[ERODED] != 0.0 || s[HELD] != 0.0) continue;
      if (s[GEO] > pair->mat[atom->type[i]].eps_ero) {
        s[ERODED] = 1.0;
        for (int k = 0; k < 6; k++) s[S0 + k] = 0.0;
        fresh++;
      }
    }
    MPI_Allreduce(&fresh, &any, 1, MPI_INT, MPI_SUM, world);
    if (any) {
      // re-evaluate the rates on the current state without the eroded atoms; the other
      // forces in f (gravity: a function of the unchanged positions) are kept
      for (int i = 0; i < nlocal; i++) {
        double *s = state[i];
        for (int k = 0; k < 3; k++) {
          s[VP0 + k] = v[i][k];
          f[i][k] -= s[FP0 + k];
        }
        s[RHOP] = s[RHO];
        s[EP] = s[E];
        for (int k = 0; k < 6; k++) s[SP0 + k] = s[S0 + k];
      }
      pair->evaluate();
    }
  }
  compute_dt_raw();
  if (landing) timer->force_timeout();
  apply_dt();
}

void FixRubbleSPH::compute_dt_raw()
{
  double **v = atom->v, **f = atom->f;
  double *h = atom->radius, *rmass = atom->rmass;
  double dmin = std::numeric_limits<double>::infinity();
  for (int i = 0; i < atom->nlocal; i++) {
    const double *s = state[i];
    if (s[ERODED] != 0.0) continue;
    const double speed = std::sqrt(v[i][0] * v[i][0] + v[i][1] * v[i][1] + v[i][2] * v[i][2]);
    double d = cfl * h[i] / (s[CS] + speed);
    if (dt_force > 0.0 && s[HELD] == 0.0) {
      const double am = std::sqrt(f[i][0] * f[i][0] + f[i][1] * f[i][1] + f[i][2] * f[i][2]) / rmass[i];
      if (am > 0.0) {
        const double da = dt_force * std::sqrt(h[i] / am);
        if (da < d) d = da;
      }
    }
    if (d < dmin) dmin = d;
  }
  MPI_Allreduce(&dmin, &dt_raw, 1, MPI_DOUBLE, MPI_MIN, world);
}

void FixRubbleSPH::apply_dt()
{
  double dt = dt_raw;
  landing = 0;
  if (tstop - t > 0.0 && (!std::isfinite(dt) || t + dt >= tstop * (1 - 1e-12))) {
    dt = tstop - t;
    landing = 1;
  }
  if (!std::isfinite(dt) || dt <= 0.0) return;
  if (dt == update->dt) return;
  update->update_time();
  update->dt = dt;
  update->dt_default = 0;
  if (force->pair) force->pair->reset_dt();
  for (auto &ifix : modify->get_fix_list()) ifix->reset_dt();
}

void FixRubbleSPH::post_run()
{
  // the run stopped at tstop through a forced timeout: let the next run go on
  timer->reset_timeout();
}

int FixRubbleSPH::modify_param(int narg, char **arg)
{
  if (strcmp(arg[0], "tstop") == 0) {
    if (narg < 2) error->all(FLERR, "fix_modify {} tstop needs a time", id);
    tstop = utils::numeric(FLERR, arg[1], false, lmp);
    apply_dt();
    return 2;
  }
  if (strcmp(arg[0], "time") == 0) {
    if (narg < 2) error->all(FLERR, "fix_modify {} time needs a time", id);
    t = utils::numeric(FLERR, arg[1], false, lmp);
    apply_dt();
    return 2;
  }
  return 0;
}

double FixRubbleSPH::compute_vector(int n)
{
  if (n == 0) return t;
  if (n == 1) return update->dt;
  if (n == 5) return dt_raw;
  double loc = 0.0, tot = 0.0;
  if (n == 2) loc = e_ext_local;
  for (int i = 0; i < atom->nlocal; i++) {
    if (n == 3) loc += state[i][FALLBACK];
    if (n == 4) loc += state[i][ERODED];
  }
  MPI_Allreduce(&loc, &tot, 1, MPI_DOUBLE, MPI_SUM, world);
  return tot;
}

double FixRubbleSPH::memory_usage()
{
  return (double) atom->nmax * NSLOT * sizeof(double);
}

void FixRubbleSPH::grow_arrays(int nmax)
{
  memory->grow(state, nmax, NSLOT, "fix_rubble_sph:state");
  array_atom = state;
}

void FixRubbleSPH::copy_arrays(int i, int j, int)
{
  memcpy(state[j], state[i], NSLOT * sizeof(double));
}

void FixRubbleSPH::set_arrays(int i)
{
  init_atom(i);
}

int FixRubbleSPH::pack_exchange(int i, double *buf)
{
  for (int k = 0; k < NSLOT; k++) buf[k] = state[i][k];
  return NSLOT;
}

int FixRubbleSPH::unpack_exchange(int nlocal, double *buf)
{
  for (int k = 0; k < NSLOT; k++) state[nlocal][k] = buf[k];
  return NSLOT;
}

int FixRubbleSPH::pack_restart(int i, double *buf)
{
  buf[0] = NSLOT + 1;
  for (int k = 0; k < NSLOT; k++) buf[k + 1] = state[i][k];
  return NSLOT + 1;
}

void FixRubbleSPH::unpack_restart(int nlocal, int nth)
{
  double **extra = atom->extra;
  int m = 0;
  for (int i = 0; i < nth; i++) m += static_cast<int>(extra[nlocal][m]);
  m++;
  for (int k = 0; k < NSLOT; k++) state[nlocal][k] = extra[nlocal][m++];
}

int FixRubbleSPH::size_restart(int)
{
  return NSLOT + 1;
}

int FixRubbleSPH::maxsize_restart()
{
  return NSLOT + 1;
}

void FixRubbleSPH::write_restart(FILE *fp)
{
  double e_ext = 0.0;
  MPI_Allreduce(&e_ext_local, &e_ext, 1, MPI_DOUBLE, MPI_SUM, world);
  if (comm->me == 0) {
    double list[NGLOBAL] = {t, tstop, dt_raw, e_ext, (double) initialized, (double) landing, update->dt};
    int size = NGLOBAL * sizeof(double);
    fwrite(&size, sizeof(int), 1, fp);
    fwrite(list, sizeof(double), NGLOBAL, fp);
  }
}

void FixRubbleSPH::restart(char *buf)
{
  auto *list = (double *) buf;
  t = list[0];
  tstop = list[1];
  dt_raw = list[2];
  e_ext_local = comm->me == 0 ? list[3] : 0.0;
  initialized = static_cast<int>(list[4]);
  landing = static_cast<int>(list[5]);
}

int FixRubbleSPH::pack_forward_comm(int n, int *list, double *buf, int, int *)
{
  int m = 0;
  for (int ii = 0; ii < n; ii++) {
    const double *s = state[list[ii]];
    for (int k = 0; k < 3; k++) buf[m++] = s[VP0 + k];
    buf[m++] = s[RHOP];
    buf[m++] = s[EP];
    for (int k = 0; k < 6; k++) buf[m++] = s[SP0 + k];
    buf[m++] = s[DMG];
    buf[m++] = s[ERODED];
  }
  return m;
}

void FixRubbleSPH::unpack_forward_comm(int n, int first, double *buf)
{
  int m = 0;
  for (int i = first; i < first + n; i++) {
    double *s = state[i];
    for (int k = 0; k < 3; k++) s[VP0 + k] = buf[m++];
    s[RHOP] = buf[m++];
    s[EP] = buf[m++];
    for (int k = 0; k < 6; k++) s[SP0 + k] = buf[m++];
    s[DMG] = buf[m++];
    s[ERODED] = buf[m++];
  }
}
