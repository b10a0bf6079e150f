"""NodeAffine gives nn.functional.linear's values and gradients, in both orientations of the weight gradient."""

import pytest
import torch

from ddt_lightning.node_affine import node_affine

# (inputs D, nodes M): more nodes than inputs takes the (x.T @ grad).T branch, fewer takes grad.T @ x.
SHAPES = [(2, 15), (20, 3), (4, 4)]


@pytest.mark.parametrize(("input_dim", "nodes"), SHAPES)
def test_values_and_gradients_match_nn_functional_linear(input_dim, nodes):
    torch.manual_seed(0)
    x = torch.randn(7, input_dim, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(nodes, input_dim, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(nodes, dtype=torch.float64, requires_grad=True)
    upstream = torch.randn(7, nodes, dtype=torch.float64)
    ours = node_affine(x, weight, bias)
    linear = torch.nn.functional.linear(x, weight, bias)
    torch.testing.assert_close(ours, linear, rtol=1e-12, atol=1e-12)
    for got, expected in zip(torch.autograd.grad(ours, (x, weight, bias), upstream),
                             torch.autograd.grad(linear, (x, weight, bias), upstream)):
        torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("input_dim", "nodes"), SHAPES)
def test_gradients_pass_gradcheck(input_dim, nodes):
    torch.manual_seed(1)
    inputs = (torch.randn(5, input_dim, dtype=torch.float64, requires_grad=True),
              torch.randn(nodes, input_dim, dtype=torch.float64, requires_grad=True),
              torch.randn(nodes, dtype=torch.float64, requires_grad=True))
    # Finite differences of the forward pass agree with the hand-written backward.
    assert torch.autograd.gradcheck(node_affine, inputs)


def test_no_input_gradient_is_formed_for_states_without_grad():
    weight = torch.randn(3, 2, requires_grad=True)
    x = torch.randn(4, 2)  # data, as in training: only the parameters need gradients
    node_affine(x, weight, torch.zeros(3, requires_grad=True)).sum().backward()
    assert x.grad is None and weight.grad is not None
    # d(sum of outputs)/d weight[m, d] = sum over states of x[:, d].
    torch.testing.assert_close(weight.grad, x.sum(0).expand(3, 2))


def test_the_state_gradient_flows_through_frozen_nodes():
    # A frozen tree (weight and bias without grad) still gives the states' gradient, as linear does.
    x = torch.randn(4, 2, dtype=torch.float64, requires_grad=True)
    weight, bias = torch.randn(3, 2, dtype=torch.float64), torch.randn(3, dtype=torch.float64)
    upstream = torch.randn(4, 3, dtype=torch.float64)
    (grad_x,) = torch.autograd.grad(node_affine(x, weight, bias), x, upstream)
    torch.testing.assert_close(grad_x, upstream @ weight, rtol=1e-12, atol=1e-12)
