"""The adjustment: one least-squares kernel (:mod:`.kernel`) and the methods
as its configurations side by side (:mod:`.planar`, :mod:`.bundle`,
:mod:`.adaptive`), the L1 refinement and its linear programs (:mod:`.l1`,
:mod:`.lp`, :mod:`.ipm`), the adaptive method's pieces (:mod:`.weights`,
:mod:`.dem_correction`), start values and datum (:mod:`.start`), blunder
removal. Builds on :mod:`..data` and :mod:`..geometry`."""
