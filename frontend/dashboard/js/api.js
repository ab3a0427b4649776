// The station's REST API (/api/v1), called with the signed-in key. The page reads and
// writes nothing else.

export const API = "/api/v1";

export class ApiError extends Error {
  constructor(status, message, field) {
    super(field ? `${message} (${field})` : message);
    this.status = status;
    this.field = field || "";
  }
}

export function query(params) {
  const search = new URLSearchParams();
  for (const [name, value] of Object.entries(params || {})) {
    if (value === null || value === undefined || value === "") continue;
    search.append(name, String(value));
  }
  const text = search.toString();
  return text ? `?${text}` : "";
}

export class Api {
  constructor(key) {
    this.key = key;
  }

  async request(method, path, { params, json, text, contentType } = {}) {
    const headers = { "X-API-Key": this.key };
    let body;
    if (json !== undefined) {
      headers["Content-Type"] = "application/json";
      body = JSON.stringify(json);
    } else if (text !== undefined) {
      headers["Content-Type"] = contentType || "text/plain";
      body = text;
    }
    const response = await fetch(`${API}${path}${query(params)}`, { method, headers, body });
    if (!response.ok) {
      let message = `${response.status} ${response.statusText}`;
      let field = "";
      try {
        const answer = await response.json();
        message = answer.error || answer.detail || message;
        field = answer.field || "";
      } catch {
        // Not JSON: keep the status line.
      }
      throw new ApiError(response.status, message, field);
    }
    return response;
  }

  async get(path, params) {
    return (await this.request("GET", path, { params })).json();
  }

  async getText(path, params) {
    return (await this.request("GET", path, { params })).text();
  }

  async post(path, json, params) {
    return (await this.request("POST", path, { json, params })).json();
  }

  async postText(path, text, params) {
    return (await this.request("POST", path, { text, params })).json();
  }
}
