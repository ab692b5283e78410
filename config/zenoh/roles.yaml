# What each role may do on the wire, for `cascade security make-profile`.
#
# A role is a Zenoh user (user/password) and, in a TLS profile, also the common name of its
# certificate: a session must present both. Key expressions are relative to `cascade/v1/`;
# `*` is any robot (write `panda0/state` to tie a driver to one robot). Anything not listed
# here is refused: the router's access_control has `default_permission: deny`.
#
#   publish    put samples                      subscribe  receive them
#   query      send queries, get the replies    answer     declare queryables, reply
#   token      hold liveliness tokens           watch      see liveliness tokens
#
# The router checks what crosses its links only: the service's own traffic, when the service
# is the router (the default), is not checked, and its entry here applies when it connects
# to a separate router (`make-profile --hub`).

service:
  publish: ["*/cmd/**", "*/goals/*/status", "*/log"]
  subscribe: ["*/**"]                       # the session log records each robot's whole tree
  query: ["*/driver/info", "*/driver/mode"]
  answer: ["*/skills/*/invoke", "*/skills/list", "*/goals/*/cancel", "*/goals/*/status", "*/service/status"]
  token: ["*/service/alive/**"]             # service/alive and service/alive/<sender>
  watch: ["*/driver/alive", "*/service/alive"]   # the latter: a second service for a robot is refused

driver:
  publish: ["*/state", "*/driver/status", "*/driver/fault"]
  subscribe: ["*/cmd/**"]
  answer: ["*/driver/info", "*/driver/mode", "*/sim/**"]
  token: ["*/driver/alive"]
  watch: ["*/service/alive/**", "*/driver/alive"]   # a sender's going frees the robot; a second driver is refused

operator:
  publish: ["replay/**"]                    # `cascade replay --republish`: never taken for live data
  subscribe: ["*/state", "*/driver/status", "*/driver/fault", "*/goals/*/status", "*/log", "replay/**"]
  query: ["*/skills/*/invoke", "*/skills/list", "*/goals/*/cancel", "*/goals/*/status", "*/service/status",
          "*/driver/info", "*/driver/mode", "*/sim/**"]
  watch: ["*/service/alive/**", "*/driver/alive"]

teacher:                                    # a command sender other than the service: `record --script`, `driver-check`
  publish: ["*/cmd/**"]
  subscribe: ["*/state", "*/driver/status", "*/driver/fault", "*/cmd/**", "*/log"]
  query: ["*/driver/info", "*/driver/mode", "*/sim/**"]
  token: ["*/service/alive/*"]              # its own sender token: the driver frees the robot when it goes
  watch: ["*/service/alive/**", "*/driver/alive"]

viewer:
  subscribe: ["*/state", "*/driver/status", "*/driver/fault", "*/goals/*/status", "*/log", "replay/**"]
  query: ["*/skills/list", "*/goals/*/status", "*/service/status", "*/driver/info"]
  watch: ["*/service/alive/**", "*/driver/alive"]
