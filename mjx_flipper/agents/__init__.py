"""Learners that act in the task (`mjx_flipper.task`); `tabular` is the paper's."""
