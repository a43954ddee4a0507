#!/usr/bin/env bash
# Fetches the pinned, checksummed assets the tests need into the user's cache.
# Nothing fetched here is committed.
set -euo pipefail
