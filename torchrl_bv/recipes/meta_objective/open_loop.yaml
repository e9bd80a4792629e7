# Open-loop meta-objective (the paper's eq. 18): the NLL of the recorded state H steps ahead,
# after rolling the mean prediction H - 1 steps with the recorded actions (H = 1 is the
# one-step NLL of the training loss); mean over K validation windows of NLL_k - u.
_target_: torchrl_bv.meta.OpenLoopNLL
horizon: 10               # H >= 1, steps ahead of the scored prediction (H - 1 open-loop steps)
num_sequences: 256        # K, windows sampled from the validation split
shift: utopia             # utopia: u = min NLL over the K windows (the paper's form); none: raw NLL
