"""Contact laws, one per file, registered by name (registry.py) and composed into force models (force_model.py).

normal/hertz.py       elastic Hertz repulsion
normal/jkr.py         JKR contact radius and force (paper Eq. 6)
normal/dmt.py         DMT: Hertz with a constant adhesive pull
damping/tsuji.py      viscous normal/tangential damping from e (Tsuji et al. 1992)
tangential/spring_history.py   tangential spring with history and Coulomb limit (Eq. 7)
rolling/constant_torque.py     rolling resistance: a constant directional torque
nonbonded/vdw.py      non-bonded van der Waals force (Eqs. 8-9)
geometry.py           ContactGeometry and PairPass: what a shape family (``jaxdem/device/shapes/``) hands the
                      force pass
"""
