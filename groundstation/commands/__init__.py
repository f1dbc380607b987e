"""The command line's sub-commands, one module each (`groundstation.cli` lists them).

Each module imports only argparse-level things at the top and the rest inside `main`: the
function-local imports here are for start-up speed (`groundstation --help` builds every
sub-command's parser and must not pay for FastAPI, numpy or matplotlib), not to dodge an
import circle (`groundstation/` has none).
"""
