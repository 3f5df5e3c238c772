"""The theory: Demonstration Policy Iteration on tabular MDPs."""
