"""Run an evolved network with nothing but torch: the exported program a run saves as best_network.pt2.

    python train.py task=servo3dof max_fevals=20000 hydra.run.dir=outputs/servo
    python examples/load_exported.py outputs/servo/best_network.pt2

Input: x, float32 [B, n_inputs] (any batch size B); output [B, n_outputs]. A network with recurrent
connections takes (x, state) with state [n_state, B] (zeros at the first step) and returns (y, state).
"""

import sys

import torch

path = sys.argv[1] if len(sys.argv) > 1 else "best_network.pt2"
program = torch.export.load(path)  # no eant_torch import: the file holds the whole computation
inputs = [node.meta["val"] for node in program.graph.nodes
          if node.op == "placeholder" and node.name in program.graph_signature.user_inputs]
n_inputs = int(inputs[0].shape[1])
controller = program.module()
x = torch.zeros(5, n_inputs)
y = controller(x) if len(inputs) == 1 else controller(x, torch.zeros(int(inputs[1].shape[0]), 5))[0]
print(f"{path}: input [B, {n_inputs}], output [B, {y.shape[1]}]; for 5 zero inputs: {y[:, 0].tolist()}")
