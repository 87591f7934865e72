import sys

try:
    from fleet.cli import main
except KeyboardInterrupt:  # Ctrl+C during the imports: nothing started, nothing to say
    sys.exit(130)

sys.exit(main())
