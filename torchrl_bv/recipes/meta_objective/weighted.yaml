# Weighted meta-objective: (1 - w) * mean + w * max of the validation NLL (raw, no utopia shift).
_target_: torchrl_bv.meta.WeightedMeanWorst
w: 0.5                    # weight of the worst validation NLL, in [0, 1]
