"""`python -m harness.private_run REQUEST ANSWER`: harness.api's run inside the private network
namespace (a module of its own so that what it pickles names importable classes)."""
import sys
from pathlib import Path

from harness.api import child

if __name__ == "__main__":
    sys.exit(child(Path(sys.argv[1]), Path(sys.argv[2])))
