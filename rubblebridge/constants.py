"""Physical constants, SI: the ground floor every module may import (it imports nothing)."""

#: Newtonian constant of gravitation, m^3 kg^-1 s^-2 (the value every engine and test uses)
G_SI = 6.674e-11
#: speed of light, m/s
C_LIGHT = 299_792_458.0
