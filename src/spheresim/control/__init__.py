"""Controllers and reference shaping: pole placement, LQR, LQI, computed torque.

Design functions return plain gain arrays (python-control does the numerics); each control law
is written once, as a compiled function on a packed parameter row and an explicit state
(:mod:`spheresim.control.compiled`, :mod:`~spheresim.control.shaping`,
:mod:`~spheresim.control.reference`). The controller blocks pack their row once and offer a
``step(t, x, ref, dt) -> commands`` interface; the batch engine, ``fly``, the real-time loop
and the tests run the same functions on the same rows.
"""
