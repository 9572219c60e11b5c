"""Obstacle-free boxes (paper Sec. III and IV-A): AABB geometry, greedy shrinking, layouts.

    B(p0, b, r) = { p | p0 + b_lo + r <= p <= p0 + b_hi - r }      (the box eroded by r)

:mod:`.boxes` (boxes, obstacle sets, clearance, the face vector b), :mod:`.shrinking` (the greedy
box B*), :mod:`.layouts` (obstacle and layout files), :mod:`.generators` (seeded layout families).
"""
