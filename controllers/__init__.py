"""Control laws of rotorftc as CasADi step functions.

Every law is ``step(t, y, r, s, dt) -> (command, s_next, diagnostics)`` (:mod:`controllers.base`,
which also runs a law compiled, :class:`~controllers.base.CasadiController`, and defines the
interfaces the simulator calls). The laws: LQR and its Chapter 6 allocation variant LQRCA
(:mod:`controllers.lqr`); the sliding-mode laws, all built on one skeleton
(:mod:`controllers.sliding_mode`): NSMC and ASMC of Chapter 3 (:mod:`controllers.smc`), cASMC,
ASMC4 and AFSMC of Chapter 4 (:mod:`controllers.ch4_smc`, with the fuzzy boundary layer
:mod:`controllers.fuzzy_boundary_layer` and the disturbance observer
:mod:`controllers.disturbance_observer`), CSMC5 and ASMC5 of Chapter 5
(:mod:`controllers.ch5_smc`) and the virtual controls ASMCA and NSMCA of Chapter 6
(:mod:`controllers.smc_allocation`); the open loop (:mod:`controllers.open_loop`). The registry
(:mod:`controllers.registry`) names them for studies, and :mod:`controllers.analysis` checks the
sliding-mode laws' boundary layer against the motor lag. Laws emit motor commands or a virtual
control; the flight-control system (:mod:`simulation`) composes them with an allocator.
"""

from .registry import LAWS, LawSpec, get_law, make_law

__all__ = ["LAWS", "LawSpec", "get_law", "make_law"]
