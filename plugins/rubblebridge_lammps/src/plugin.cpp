/* rubblebridge LAMMPS plugin: registration (LAMMPS plugin API, `plugin load rubble.so`).
 * RB_LAMMPS_VERSION is the version string of the LAMMPS library the plugin is built for
 * (the record must match it); the build passes it on the compile line. */

#include "fix_rubble_peri_bonds.h"
#include "fix_rubble_sph.h"
#include "pair_rubble_sph.h"

using namespace LAMMPS_NS;

extern "C" {
typedef void *(lammpsplugin_factory1)(void *);
typedef void *(lammpsplugin_factory2)(void *, int, char **);
typedef struct {
  const char *version;
  const char *style;
  const char *name;
  const char *info;
  const char *author;
  union {
    lammpsplugin_factory1 *v1;
    lammpsplugin_factory2 *v2;
  } creator;
  void *handle;
} lammpsplugin_t;
typedef void (*lammpsplugin_regfunc)(lammpsplugin_t *, void *);
}

static Pair *pair_creator(LAMMPS *lmp)
{
  return new PairRubbleSPH(lmp);
}

static Fix *fix_creator(LAMMPS *lmp, int argc, char **argv)
{
  return new FixRubbleSPH(lmp, argc, argv);
}

static Fix *peri_bonds_creator(LAMMPS *lmp, int argc, char **argv)
{
  return new FixRubblePeriBonds(lmp, argc, argv);
}

extern "C" void lammpsplugin_init(void *lmp, void *handle, void *regfunc)
{
  auto reg = (lammpsplugin_regfunc) regfunc;
  lammpsplugin_t p;
  p.version = RB_LAMMPS_VERSION;
  p.author = "rubblebridge";
  p.handle = handle;
  p.style = "pair";
  p.name = "rubble/sph";
  p.info = "rubblebridge SPH solid: Mie-Grueneisen, Collins strength, Ivanov damage, corrected gradient";
  p.creator.v1 = (lammpsplugin_factory1 *) &pair_creator;
  (*reg)(&p, lmp);
  p.style = "fix";
  p.name = "rubble/sph";
  p.info = "rubblebridge SPH solid: state, leapfrog integration, erosion, Courant step";
  p.creator.v2 = (lammpsplugin_factory2 *) &fix_creator;
  (*reg)(&p, lmp);
  p.name = "rubble/peri/bonds";
  p.info = "rubblebridge: energy of the bonds pair peri/pmb breaks (stored energy and last half-kick work)";
  p.creator.v2 = (lammpsplugin_factory2 *) &peri_bonds_creator;
  (*reg)(&p, lmp);
}
