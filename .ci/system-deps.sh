# Helpers for the Makefile: install a Debian package when running as root, or say the exact command.
need_lib() {  # need_lib SONAME PACKAGE WHY
  if ldconfig -p 2>/dev/null | grep -q "$1"; then return 0; fi
  need_apt "$2" "$3"
}

need_apt() {  # need_apt PACKAGE WHY
  if dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; then return 0; fi
  if [ "$(id -u)" = 0 ]; then
    echo "installing $1 (needed by $2)"
    export DEBIAN_FRONTEND=noninteractive
    (apt-get install -y -q "$1" >/dev/null 2>&1) || { apt-get update -q >/dev/null && apt-get install -y -q "$1" >/dev/null; }
  else
    echo "rvdslam needs the system package $1 (for $2): run  sudo apt-get install -y $1  and try again" >&2
    exit 1
  fi
}
