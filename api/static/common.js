// Shared by the plan list and the viewer: API calls with the caller's key, errors in the API's one shape.

// An API key given once as `#key=...` is kept in this browser (the fragment never reaches the server).
const fromHash = new URLSearchParams(location.hash.slice(1)).get('key');
if (fromHash) {
  localStorage.setItem('spiral-inspect.api-key', fromHash);
  history.replaceState(null, '', location.pathname + location.search);
}
const apiKey = localStorage.getItem('spiral-inspect.api-key');

export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

export async function api(path, as = 'json') {
  const response = await fetch(path, { headers: apiKey ? { 'X-API-Key': apiKey } : {} });
  if (!response.ok) {
    let code = 'http_' + response.status;
    let message = response.statusText;
    try {
      const body = await response.json();
      code = body.error.code;
      message = body.error.message;
    } catch (_) { /* not the API's error shape (a proxy's page): keep the status line */ }
    throw new ApiError(response.status, code, message);
  }
  return as === 'json' ? response.json() : as === 'blob' ? response.blob() : response.arrayBuffer();
}

// A link that works with a key too: plain links cannot send headers, so with a key the file is fetched.
export function downloadLink(href, text, filename) {
  const a = document.createElement('a');
  a.href = href;
  a.textContent = text;
  if (apiKey) {
    a.addEventListener('click', async (event) => {
      event.preventDefault();
      const url = URL.createObjectURL(await api(href, 'blob'));
      const save = Object.assign(document.createElement('a'), { href: url, download: filename || '' });
      save.click();
      setTimeout(() => URL.revokeObjectURL(url), 10000);
    });
  }
  return a;
}

export async function imageInto(img, href) {
  img.src = URL.createObjectURL(await api(href, 'blob'));
}

export const pct = (x) => (x == null ? '–' : (100 * x).toFixed(1) + ' %');
export const metres = (x) => (x == null ? '–' : x.toFixed(1) + ' m');
export function duration(seconds) {
  if (seconds == null) return '–';
  if (seconds < 60) return seconds.toFixed(1) + ' s';
  const m = Math.floor(seconds / 60);
  return `${m} min ${Math.round(seconds - 60 * m)} s`;
}

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'class') node.className = v;
    else if (k.startsWith('data-')) node.setAttribute(k, v);
    else node[k] = v;
  }
  for (const c of children) node.append(c instanceof Node ? c : document.createTextNode(c ?? ''));
  return node;
}
