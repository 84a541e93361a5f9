"""paper_repro: reproduction of CPPO (Ying et al., IJCAI-22).

Modules, one home per concept:

* ``risk``      -- VaR / CVaR (Definition 1), Rockafellar-Uryasev form, lower-tail means.
* ``tabular``   -- small tabular MDPs: exact evaluation, d^pi, VFR, perturbations, adversaries.
* ``theory``    -- numerical checks of Theorems 1-4 and of the Appendix B gradients.
* ``notebooks`` -- runs the papermill notebooks into build/ and figures/.
"""

__version__ = "0.1.0"
