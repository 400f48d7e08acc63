import sys

try:  # Ctrl-C while the command line loads (numpy, Warp): the same exit as during a render
    from .cli import main
except KeyboardInterrupt:
    print("interrupted: no output was replaced", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
