#!/usr/bin/env bash
# Installs the few Debian packages aircap needs beyond Python itself, only where missing:
#   python3-venv   (ensurepip, so `python3 -m venv` works on a minimal Debian)
#   libpango-1.0-0 (WeasyPrint renders the PDF report with Pango)
#   poppler-utils  (pdftotext/pdftoppm: the report tests read the PDF as a person would)
#   fonts-dejavu-core (a font for the PDF, so text never falls back to boxes)
#   libharfbuzz-subset0 (WeasyPrint subsets the PDF's fonts with it; without it fontTools
#                  does, which is slower; the renderer sets SOURCE_DATE_EPOCH either way)
#   chromium-headless-shell (the report's browser layout test renders the HTML in it)
# Needs root (or passwordless sudo) only when something is missing.
set -euo pipefail
py=${PY:-$(command -v python3.11 || command -v python3)}
need=()
"$py" -c 'import ensurepip' 2>/dev/null || need+=(python3-venv)
ldconfig -p 2>/dev/null | grep -q 'libpango-1.0.so' || need+=(libpango-1.0-0 libpangoft2-1.0-0)
command -v pdftotext >/dev/null 2>&1 || need+=(poppler-utils)
fc-list 2>/dev/null | grep -qi dejavu || need+=(fonts-dejavu-core fontconfig)
ldconfig -p 2>/dev/null | grep -q 'libharfbuzz-subset.so.0' || need+=(libharfbuzz-subset0)
command -v chromium-headless-shell >/dev/null 2>&1 || command -v chromium >/dev/null 2>&1 || need+=(chromium-headless-shell)
[ ${#need[@]} -eq 0 ] && exit 0
echo "aircap: installing system packages: ${need[*]}"
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo -n"
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
