# The robots' messages (conncbf/core/estimation/comm.py), read by estimator.kind=power|yang. Keys,
# types and defaults: conncbf.core.estimation.CommParams (the schema is generated from it).
#   loss   probability in [0, 1) that one message (one direction, one round) is lost (Bernoulli,
#          seeded by the run's seed); an exchange counts only when both directions arrived
#   delay  rounds between sending and receiving a message (integer >= 0); the estimators then slow
#          their step by conncbf.core.estimation.comm.delay_factor(delay) and need more rounds
