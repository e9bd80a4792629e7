# Weighted meta-objective (the paper's eq. 17): (1 - w) * mean + w * max of the validation
# losses l_i = NLL_i - u, per agent and then averaged over agents.
_target_: torchrl_bv.meta.WeightedMeanWorst
w: 0.5                    # weight of the worst validation loss, in [0, 1]
shift: utopia             # utopia: u = min NLL over the validation set (the paper's form); none: raw NLL
