/* rubblebridge LAMMPS plugin: the per-atom state held by fix rubble/sph (one row of NSLOT
 * doubles per atom, local and ghost). The Python side reads and writes the same columns by
 * name (rubblebridge_lammps.rubble.COLUMNS); keep both lists in the same order. */
#ifndef RUBBLE_STATE_H
#define RUBBLE_STATE_H

namespace RubbleBridge {

enum Slot {
  RHO = 0,       // density, kg/m^3
  E = 1,         // specific internal energy, J/kg
  S0 = 2,        // deviatoric stress xx yy zz xy xz yz (2..7), Pa
  EPSP = 8,      // accumulated plastic strain
  DMG = 9,       // damage D
  GEO = 10,      // geometric strain (erosion)
  ERODED = 11,   // 1 once eroded
  HELD = 12,     // 1 for fixed-velocity (piston) particles
  DRHO = 13,     // rates of the last evaluation: drho/dt
  DE = 14,       // de/dt
  DS0 = 15,      // dS/dt (15..20)
  GEORATE = 21,  // equivalent strain rate, 1/s
  CS = 22,       // longitudinal sound speed of the evaluated state, m/s
  P = 23,        // pressure of the evaluated state, Pa
  VP0 = 24,      // predicted velocity (24..26)
  RHOP = 27,     // predicted density
  EP = 28,       // predicted energy
  SP0 = 29,      // predicted deviatoric stress (29..34)
  FP0 = 35,      // force of the pair style alone (35..37), N
  VFIX0 = 38,    // held velocity (38..40)
  GEOOLD = 41,   // equivalent strain rate of the previous evaluation
  FALLBACK = 42, // 1 where the gradient correction fell back to the plain gradient
  GN0 = 43,      // short-range self-gravity of the pair style (43..45), m/s^2, without G's ramp
  GNPHI = 46,    // its potential, J/kg
  NSLOT = 47
};

//! columns forwarded to ghost atoms before every force evaluation
constexpr int NFORWARD = 13;    // VP0..VP0+2, RHOP, EP, SP0..SP0+5, DMG, ERODED

}    // namespace RubbleBridge

#endif
