"""The discrete problem of a scene: its composition from the scene (the surface, the energy,
the unknowns the model calls for), the initial state, and GradientFlow -- the state y and
its rate, the compiled forms of forms/, and what is measured at a state.
"""
from run.problem.gradient_flow import GradientFlow  # noqa: F401
from run.problem.compose import build_problem  # noqa: F401,E402
from run.problem.initial import set_initial_state  # noqa: F401,E402
