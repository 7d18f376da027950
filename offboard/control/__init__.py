"""The paper's controller, as pure math (no I/O).

spring.py    spatial spring, eqs. (12)-(14), closed form (ERRATA)
observer.py  momentum-based interaction wrench observer, eqs. (23)-(26)
tracking.py  PI wrench tracking, eq. (22), corrected sign
tank.py      energy tank, eqs. (34)-(37), in E_t and in discrete time
records.py   the controller's data as named numpy records (measured state,
             reference, parameters, model, controller state, outputs)
controller.py  composes them with the damper (15), gravity compensation and
             the impedance law (16) into one control step
"""
