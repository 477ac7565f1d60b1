"""Experiments compose the rest: data → training → evaluation → results and plots."""
