# @package _global_
# World model of LunarLander (8-D state, 2-D action): 3 hidden layers x 100 ReLU units.
model:                    # world model: (observation, action) -> diagonal Gaussian over the next state
  _target_: torchrl_bv.modules.GaussianWorldModel
  observation_dim: 8      # x, y, vx, vy, angle, angular velocity, two leg contacts
  action_dim: 2           # main and lateral engine throttles
  hidden_sizes: [100, 100, 100]  # 3 hidden layers x 100 units
  activation_class:       # activation after each hidden layer
    _target_: hydra.utils.get_class
    path: torch.nn.ReLU   # any torch.nn.Module class, e.g. torch.nn.Tanh
