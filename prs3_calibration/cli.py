# Copyright 2026 The prs3_calibration authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""Placeholder for the prs3-calib command line (offline solve, plan, demo, service client)."""

import sys

USAGE = 'usage: prs3-calib {solve,plan,demo,call} ...'


def main(argv=None):
    """Print the usage, say that no subcommand is implemented yet and return exit status 2."""
    args = sys.argv[1:] if argv is None else argv
    print(USAGE, file=sys.stderr)
    command = args[0] if args else '(none)'
    print(f'prs3-calib: subcommand {command!r} is not implemented yet.', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
