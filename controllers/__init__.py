"""Control laws of rotorftc as CasADi step functions: the LQR and its Chapter 6 allocation
variant LQRCA (``controllers.lqr``), the Chapter 3 sliding-mode laws NSMC and ASMC that command
the motors (``controllers.smc``), the Chapter 6 sliding-mode virtual controls ASMCA and NSMCA
that feed an allocator (``controllers.smc_allocation``), the Chapter 4 adaptive sliding-mode laws
cASMC, ASMC4 and AFSMC with their fuzzy boundary layer and disturbance observer
(``controllers.ch4_smc``, ``controllers.fuzzy_boundary_layer``,
``controllers.disturbance_observer``), the CasADi controller base that runs a law compiled in the
simulator (``controllers.base``), and the registry that names them all
(``controllers.registry``)."""

from .registry import LAWS, LawSpec, get_law, make_law

__all__ = ["LAWS", "LawSpec", "get_law", "make_law"]
