"""``python -m quadctl.recorder write OUT.mcap``: the log's writer process."""

import sys

from quadctl.recorder.process import writer_main

if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "write":
        sys.exit(writer_main(sys.argv[2]))
    print("usage: python -m quadctl.recorder write OUT.mcap", file=sys.stderr)
    sys.exit(2)
