"""`python -m impactsim ...`: the command line (`impactsim.cli`), for where the console script
is not on PATH."""

from .cli import main

if __name__ == "__main__":
    main()
