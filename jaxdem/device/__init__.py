"""The device side: what runs inside the compiled step (pure JAX over pytrees).

state.py, domain.py, materials.py     particle state, periodic box and plates, material mixing rules
neighbors.py                          cell-list neighbour search with pair history
contact/                              contact laws registered by name, sphere and superquadric contact geometry
shapes/                               superquadric surface, support and inertia
integrate.py, quaternion.py           velocity Verlet for translation and rotation; quaternion and frame maths
forces.py, step.py                    forces and torques of a state; one time step and a scanned chunk
engine.py                             build(spec) -> Engine: the compiled functions of one set of settings
"""
