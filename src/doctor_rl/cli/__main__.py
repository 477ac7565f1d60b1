"""``python -m doctor_rl.cli``."""

from doctor_rl.cli import main

main()
