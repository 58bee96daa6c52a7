import sys

from trundle.cli import main

sys.exit(main())
