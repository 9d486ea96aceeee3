apiVersion: 1
providers:
  - name: guardad
    folder: GuardAD
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
      foldersFromFilesStructure: false
