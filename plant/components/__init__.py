"""One module per physical component, each a pure function of state, inputs and parameters to
forces and moments in body FRD axes (N, N m). They are summed in one place: plant/vehicle.py.

Contract: a component takes scalars and the packed parameter vector (plant/params.py) and
returns a 6-tuple (fx, fy, fz, mx, my, mz), or documented scalars; it allocates nothing, so the
single-vehicle and batched paths share it unchanged.
"""
