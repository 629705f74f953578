# The robots' estimate of lambda2 and of the Fiedler vector (conncbf/core/estimation/). The keys,
# types and defaults are those of conncbf.core.estimation.EstimatorParams (the schema is generated
# from it), so nothing is restated here. Override on the command line, e.g. `estimator.kind=power`.
#   kind         exact: the dense eigen-solve (the paper's centralized filter) | power: deflated power
#                iteration (Bertrand & Moonen 2013) | yang: Yang et al. 2010 (PI consensus)
#   rounds       message rounds with the current neighbours per control step
#   margin       the connectivity barrier keeps this margin for the estimation error:
#                h = min_i lambda2_hat_i - eps - margin
#   margin_mode  fixed: margin | bound: the estimator's own error bound + margin (exact only:
#                power and yang give no bound on lambda2, docs/design.md#decentralized-connectivity)
