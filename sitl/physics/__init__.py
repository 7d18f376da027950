"""The simulated vehicle's physics (pure math, no I/O).

rigid_body.py  SE(3) rigid body, eqs. (4)-(5), RKMK4 geometric integrator
contact.py     compliant walls (unilateral spring-damper, Coulomb friction),
               ground plane; true contact wrench and environment power
vehicle.py     rotors (first-order lag, limits, drag torque) + the above,
               one ``step`` for the plant runner
sensors.py     fused-state error model (noise, bias, latency, rate)
"""
