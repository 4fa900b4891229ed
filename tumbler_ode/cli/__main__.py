"""`python -m tumbler_ode.cli`: the `tumbler-ode` command."""

from tumbler_ode.cli import console

console()
