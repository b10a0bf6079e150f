"""Policies on a learned reward, judged by the true reward.

``stats`` aggregates per-seed results (IQM, bootstrap CI, % of the true-reward policy, probability of
improvement); ``planning`` plans exactly in the MNIST gridworld; ``figures`` draws the command's figures.
"""
